# Types for Cython's compilation of geometry_kernel.py (pure-Python mode: the .py is the source;
# this file only declares). Built by setup.py when a C compiler is present.
import cython
from libc cimport math

cpdef object path_rows(object thigh_length_m, object muscles)

@cython.locals(r=Py_ssize_t, kind=double, length=double, inv=double, w=double)
cpdef (double, double, double) muscle_path(const double[::1] rows, Py_ssize_t i, double c1, double s1,
                                           double c2, double s2, double c12, double s12) noexcept nogil

@cython.locals(i=Py_ssize_t, length=double, rh=double, rk=double)
cpdef void paths_into(const double[::1] rows, Py_ssize_t n, double c1, double s1, double c2, double s2, double c12,
                      double s12, double[::1] out, Py_ssize_t at) noexcept nogil

cdef class MusclePaths:
    cdef const double[::1] rows
    cdef Py_ssize_t n

    @cython.locals(rows="const double[::1]", c1=double, s1=double, c2=double, s2=double, c12=double, s12=double,
                   i=Py_ssize_t, length=double, rh=double, rk=double)
    cpdef tuple at(self, double q1, double q2)

    @cython.locals(rows="const double[::1]", c1=double, s1=double, c2=double, s2=double, c12=double, s12=double,
                   i=Py_ssize_t, k=Py_ssize_t, L=double, rh=double, rk=double)
    cpdef void fill(self, const double[::1] q1, const double[::1] q2, double[:, ::1] length,
                    double[:, ::1] contraction, double[:, ::1] r_hip, double[:, ::1] r_knee)

# Layout constants: C integers in the compiled module (used inside nogil code).
cdef Py_ssize_t ROW, R_KIND, R_INV_REST, R_K
cdef double PELVIS_THIGH, THIGH_SHANK, PELVIS_SHANK
