# Types for Cython's compilation of pam_kernel.py (pure-Python mode: the .py is the source).
import cython
from libc cimport math

cdef int BELOW_REACH, ABOVE_REACH, INVALID_INPUT, EXTRAPOLATED
cdef double _INF

cdef class PamKernel:
    cdef double a1, a2, a3, a4, a5, a6, a7, a8, a9, lo, hi, contraction_max

    cpdef double polynomial(self, double x, double y) noexcept

    @cython.locals(f=double)
    cpdef double force(self, double x, double y) noexcept

    @cython.locals(lo=double, hi=double, v=double)
    cpdef (double, double) branch(self, double a, double b) noexcept

    cpdef (double, double) physical_branch(self, double y) noexcept

    @cython.locals(a=double, b=double, c=double, xs=double, xe=double, fs=double, fe=double)
    cpdef (double, double) force_bounds(self, double y) noexcept

    @cython.locals(lo=double, hi=double, flags=int, a=double, b=double, c0=double, c=double, d=double, s=double,
                   den=double, x=double, xs=double, xe=double, fs=double, fe=double, mid=double, _=int)
    cpdef tuple pressure_for_force(self, double force_n, double y)
