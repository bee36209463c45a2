# Types for Cython's compilation of kernel.py (pure-Python mode: the .py is the source; this file
# only declares). Built by setup.py when a C compiler is present.
import cython
from libc cimport math
from controller.model.geometry_kernel cimport paths_into

cdef double HANGING_HIP_RAD, INV_HYSTERESIS_VELOCITY, INV_COULOMB_VELOCITY
cdef Py_ssize_t N_M, P_DT, P_AF, P_AH, P_HYST, P_W, P_B1, P_B2, P_K1, P_K2, P_C1, P_C2
cdef Py_ssize_t P_KA, P_KB, P_KC, P_KG1, P_KG2, P_LO1, P_HI1, P_LO2, P_HI2, P_RK4, P_PAM
cdef Py_ssize_t S_Q1, S_Q2, S_V1, S_V2, S_P, S_PM, S_G

@cython.locals(e=double, t=double)
cdef inline double smooth_sign(double x) noexcept nogil

@cython.locals(c1=double, s1=double, c2=double, s2=double, c12=double, s12=double, t1=double, t2=double,
               a1=double, a2=double, a3=double, a4=double, a5=double, a6=double, a7=double, a8=double,
               a9=double, i=Py_ssize_t, length=double, rh=double, rk=double, y=double, p=double, f=double,
               hysteresis=double, ka=double, kb=double, kc=double, m11=double, m12=double, g12=double,
               r1=double, r2=double, idet=double, a1u=double, a2u=double, case=int, h1=double, h2=double)
cpdef (double, double, double, double) accel(const double[::1] par, const double[::1] rows, double[::1] x,
                                            double q1, double q2, double v1, double v2) noexcept nogil

@cython.locals(into1=bint, into2=bint, y1=double, y2=double)
cdef inline int held_case(bint lo1, bint hi1, bint lo2, bint hi2, double x1, double x2, double m11, double m12,
                   double m22) noexcept nogil

cdef inline (double, double) held_apply(int case, double z1, double z2, double m11, double m12, double m22) noexcept nogil

@cython.locals(dt=double, h=double, q1=double, q2=double, v1=double, v2=double, rk4=bint, lo1=double,
               hi1=double, lo2=double, hi2=double, i=Py_ssize_t, e=double,
               ka1u=double, ka2u=double, ka1=double, ka2=double, kb1u=double, kb2u=double, kb1=double, kb2=double,
               kc1u=double, kc2u=double, kc1=double, kc2=double, kd1u=double, kd2u=double, kd1=double, kd2=double,
               vb1=double, vb2=double, vc1=double, vc2=double, vd1=double, vd2=double, s6=double,
               n1=double, n2=double, f1=double, f2=double, c2=double, m11=double, m12=double, kc=double, case=int)
cpdef void step(const double[::1] par, const double[::1] rows, double[::1] x, const double[::1] u,
                Py_ssize_t n) noexcept nogil

cdef class Rig:
    cdef const double[::1] par, rows, u
    cdef double[::1] x
    cpdef void advance(self, Py_ssize_t n)

@cython.locals(b=Py_ssize_t)
cpdef void step_batch(const double[:, ::1] par, const double[::1] rows, double[:, ::1] x,
                      const double[:, ::1] u, Py_ssize_t n) noexcept nogil

@cython.locals(b=Py_ssize_t, k=Py_ssize_t, i=Py_ssize_t, cap=double, value=double)
cpdef void replay_batch(const double[:, ::1] par, const double[::1] rows, double[:, ::1] x, double[:, ::1] u,
                        const double[:, ::1] commands, const double[::1] supply, Py_ssize_t n,
                        double[:, :, ::1] out_q, double[:, :, ::1] out_p) noexcept nogil

@cython.locals(row=list, i=Py_ssize_t, j=Py_ssize_t)
cpdef list pack_numbers(dt_s, lag_step, lag_half_step, hysteresis_n, force_factor, damping, stiffness, coulomb,
                        rigid_body, end_stops, rk4, pam)
