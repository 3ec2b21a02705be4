/* The velocity PID's step in C (fmus/velocity_pid/pid.py, advance_and_prefilter): pid.advance and
 * the command prefilter's held step (fmus/common/prefilter.py, held_step) with the Python code's
 * floating-point operations in its order, libm's exp as Python's math.exp, and the prefilter's 3x3
 * product by the cblas_dgemv numpy's dot calls (fmus.common.kernels.numpy_blas): the same bits.
 * Built with -ffp-contract=off (no fused multiply-add): see setup.py.
 *
 * step(out_r, r, hold, r_c, I, x_f, e, h, gains, dgemv) -> (I, x_f) or None
 *     out_r = the prefilter state after h (hold: Ad row by row, then Bd, 12 entries; r_c held);
 *     (I, x_f) the PID state after h; gains = (Kp, Ki, Kd, T_f, limits, Phi_min, Phi_max).
 *     None where Python would raise (T_f = 0): the caller runs the Python code.
 */
#define Py_LIMITED_API 0x030B0000
#include <Python.h>
#include <math.h>
#include <stdint.h>
#include <string.h>

typedef void (*dgemv_fn)(int order, int trans, int64_t m, int64_t n, double alpha, const double *a, int64_t lda,
                         const double *x, int64_t incx, double beta, double *y, int64_t incy);

static int take(PyObject *obj, Py_buffer *v, int writable, Py_ssize_t n, const char *what)
{
    if (PyObject_GetBuffer(obj, v, (writable ? PyBUF_WRITABLE : 0) | PyBUF_FORMAT | PyBUF_C_CONTIGUOUS) < 0) return -1;
    const char *f = v->format ? v->format : "B";
    if (f[0] == '=' || f[0] == '@' || f[0] == '<') f++;
    if (v->itemsize != 8 || f[0] != 'd' || f[1] != '\0' || v->len != n * 8) {
        PyErr_Format(PyExc_TypeError, "%s: expected a contiguous float64 array of %zd entries", what, n);
        PyBuffer_Release(v);
        return -1;
    }
    return 0;
}

static PyObject *step(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    (void)self;
    if (nargs != 10 || !PyTuple_Check(args[8]) || PyTuple_Size(args[8]) != 7) {
        PyErr_SetString(PyExc_TypeError, "step(out_r, r, hold, r_c, I, x_f, e, h, gains: tuple of 7, dgemv)");
        return NULL;
    }
    double v[5], g[7];
    for (int i = 0; i < 5; i++) v[i] = PyFloat_AsDouble(args[3 + i]);
    for (int i = 0; i < 7; i++) g[i] = PyFloat_AsDouble(PyTuple_GetItem(args[8], i));
    dgemv_fn dgemv = (dgemv_fn)PyLong_AsVoidPtr(args[9]);
    if (PyErr_Occurred()) return NULL;
    if (dgemv == NULL) {
        PyErr_SetString(PyExc_ValueError, "dgemv: expected the address of numpy's cblas_dgemv");
        return NULL;
    }
    const double r_c = v[0], I = v[1], x_f = v[2], e = v[3], h = v[4];
    const double Kp = g[0], Ki = g[1], Kd = g[2], T_f = g[3], Phi_min = g[5], Phi_max = g[6];
    const int limits = g[4] != 0.0;
    if (T_f == 0.0) Py_RETURN_NONE; /* Python divides by zero */
    Py_buffer b[3];
    if (take(args[0], &b[0], 1, 3, "out_r")) return NULL;
    if (take(args[1], &b[1], 0, 3, "r")) {
        PyBuffer_Release(&b[0]);
        return NULL;
    }
    if (take(args[2], &b[2], 0, 12, "hold")) {
        PyBuffer_Release(&b[0]);
        PyBuffer_Release(&b[1]);
        return NULL;
    }
    /* pid.advance */
    int saturated = 0;
    if (limits) {
        const double D = (e - x_f) / T_f;
        const double u = Kp * e + Ki * I + Kd * D;
        saturated = (u > Phi_max && e > 0.0) || (u < Phi_min && e < 0.0);
    }
    const double I1 = saturated ? I : I + e * h;
    const double x_f1 = e + (x_f - e) * exp(-h / T_f);
    /* prefilter.held_step: Ad.dot(r) by numpy's BLAS, then + Bd * r_c in floats */
    const double *hd = (const double *)b[2].buf;
    double a[3] = {0.0, 0.0, 0.0};
    dgemv(101, 111, 3, 3, 1.0, hd, 3, (const double *)b[1].buf, 1, 0.0, a, 1);
    double *out = (double *)b[0].buf;
    out[0] = a[0] + hd[9] * r_c;
    out[1] = a[1] + hd[10] * r_c;
    out[2] = a[2] + hd[11] * r_c;
    for (int i = 0; i < 3; i++) PyBuffer_Release(&b[i]);
    return Py_BuildValue("(dd)", I1, x_f1);
}

static PyMethodDef methods[] = {
    {"step", (PyCFunction)(void (*)(void))step, METH_FASTCALL, "the PID and its prefilter over one step"},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {PyModuleDef_HEAD_INIT, "_pid", NULL, -1, methods, NULL, NULL, NULL, NULL};

PyMODINIT_FUNC PyInit__pid(void) { return PyModule_Create(&module); }
