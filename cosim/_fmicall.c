/* The master's three calls of every step (cosim/fmu.py, FmuSlave: fmi2GetReal, fmi2SetReal,
 * fmi2DoStep) made from C: the FMU's own functions with the same arguments, without ctypes' and
 * libffi's per-call conversions (~0.3-0.4 us a call). Optional: FmuSlave calls them through ctypes
 * where this module is not built.
 *
 * get(fn, component, vr, n, values, nogil) -> status     fmi2GetReal(component, vr, n, values)
 * get_finite(...same...) -> status, or -1 where the call succeeded and a value read is not finite
 * set(fn, component, vr, n, values, nogil) -> status     fmi2SetReal(component, vr, n, values)
 * set_from(fn, component, vr, n, values, base, src, nogil) -> status
 *     values[i] = base[src[i]] for i < n (src: intp indices), then fmi2SetReal as set()
 * step(fn, component, t, h, nogil) -> status              fmi2DoStep(component, t, h, fmi2True)
 *
 * fn, component, vr and values are addresses (Python ints); nogil releases the GIL during the call
 * (an FMU that runs Python in this interpreter takes it back at once: the master passes 0 for those).
 */
#define Py_LIMITED_API 0x030A0000
#include <Python.h>
#include <math.h>
#include <stddef.h>

typedef int (*values_fn)(void *c, const unsigned int *vr, size_t n, double *values);
typedef int (*step_fn)(void *c, double t, double h, int no_prior);

static int addresses(PyObject *const *args, int k, void **out)
{
    for (int i = 0; i < k; i++) {
        out[i] = PyLong_AsVoidPtr(args[i]);
        if (out[i] == NULL && PyErr_Occurred()) return -1;
    }
    if (out[0] == NULL || out[1] == NULL) {
        PyErr_SetString(PyExc_ValueError, "fn and component: expected addresses, not 0");
        return -1;
    }
    return 0;
}

/* mode 0: get or set; 1: get, then -1 for a value read that is not finite; 2: set from base[src] */
static PyObject *values_call(PyObject *const *args, Py_ssize_t nargs, const char *usage, int mode)
{
    if (nargs != (mode == 2 ? 8 : 6)) {
        PyErr_SetString(PyExc_TypeError, usage);
        return NULL;
    }
    void *p[3];
    if (addresses(args, 3, p)) return NULL;
    const size_t n = PyLong_AsSize_t(args[3]);
    void *values = PyLong_AsVoidPtr(args[4]);
    void *base = mode == 2 ? PyLong_AsVoidPtr(args[5]) : NULL, *src = mode == 2 ? PyLong_AsVoidPtr(args[6]) : NULL;
    const int nogil = PyObject_IsTrue(args[mode == 2 ? 7 : 5]);
    if (PyErr_Occurred()) return NULL;
    if (n > 0 && (p[2] == NULL || values == NULL || (mode == 2 && (base == NULL || src == NULL)))) {
        PyErr_SetString(PyExc_ValueError, "vr, values (and base, src): expected addresses, not 0");
        return NULL;
    }
    if (mode == 2) {
        const Py_ssize_t *ix = (const Py_ssize_t *)src;
        for (size_t i = 0; i < n; i++) ((double *)values)[i] = ((const double *)base)[ix[i]];
    }
    values_fn f = (values_fn)p[0];
    int status;
    if (nogil) {
        Py_BEGIN_ALLOW_THREADS
        status = f(p[1], (const unsigned int *)p[2], n, (double *)values);
        Py_END_ALLOW_THREADS
    } else {
        status = f(p[1], (const unsigned int *)p[2], n, (double *)values);
    }
    if (PyErr_Occurred()) return NULL; /* an FMU running Python left an error set: not ours to hide */
    if (mode == 1 && status <= 1) {
        for (size_t i = 0; i < n; i++) {
            if (!isfinite(((const double *)values)[i])) return PyLong_FromLong(-1);
        }
    }
    return PyLong_FromLong(status);
}

static PyObject *get(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    (void)self;
    return values_call(args, nargs, "get(fn, component, vr, n, values, nogil)", 0);
}

static PyObject *get_finite(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    (void)self;
    return values_call(args, nargs, "get_finite(fn, component, vr, n, values, nogil)", 1);
}

static PyObject *set(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    (void)self;
    return values_call(args, nargs, "set(fn, component, vr, n, values, nogil)", 0);
}

static PyObject *set_from(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    (void)self;
    return values_call(args, nargs, "set_from(fn, component, vr, n, values, base, src, nogil)", 2);
}

static PyObject *step(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    (void)self;
    if (nargs != 5) {
        PyErr_SetString(PyExc_TypeError, "step(fn, component, t, h, nogil)");
        return NULL;
    }
    void *p[2];
    if (addresses(args, 2, p)) return NULL;
    const double t = PyFloat_AsDouble(args[2]), h = PyFloat_AsDouble(args[3]);
    const int nogil = PyObject_IsTrue(args[4]);
    if (PyErr_Occurred()) return NULL;
    step_fn f = (step_fn)p[0];
    int status;
    if (nogil) {
        Py_BEGIN_ALLOW_THREADS
        status = f(p[1], t, h, 1);
        Py_END_ALLOW_THREADS
    } else {
        status = f(p[1], t, h, 1);
    }
    if (PyErr_Occurred()) return NULL;
    return PyLong_FromLong(status);
}

static PyMethodDef methods[] = {
    {"get", (PyCFunction)(void (*)(void))get, METH_FASTCALL, "fmi2GetReal"},
    {"get_finite", (PyCFunction)(void (*)(void))get_finite, METH_FASTCALL, "fmi2GetReal, then a finite check"},
    {"set", (PyCFunction)(void (*)(void))set, METH_FASTCALL, "fmi2SetReal"},
    {"set_from", (PyCFunction)(void (*)(void))set_from, METH_FASTCALL, "a gather, then fmi2SetReal"},
    {"step", (PyCFunction)(void (*)(void))step, METH_FASTCALL, "fmi2DoStep"},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {PyModuleDef_HEAD_INIT, "_fmicall", NULL, -1, methods, NULL, NULL, NULL, NULL};

PyMODINIT_FUNC PyInit__fmicall(void) { return PyModule_Create(&module); }
