/* The controller's elementwise array steps in C (fmus/gndsc_controller/rbf.py and gndsc.py): each
 * function does, element by element, the IEEE operations of the numpy statements it replaces, in
 * their order, so the results are the same to the bit. The exponentials and the dot products stay
 * numpy's. Built with -ffp-contract=off (no fused multiply-add): see setup.py.
 *
 * factors(values, where, c, nk, out)          out[i] = ((values[where[i]] - c[i])^2) * nk[i]
 * gather(out, e, idx)                          out[j] = e[idx[0][j]] * e[idx[1][j]] * ... (left to right)
 * rates(out, theta, w, d, g, n1, k1, k3)       out[i] = (theta[i] k + d[i] w[i]) g[i], k = k1 below n1, else k3
 * euler(out, s, dw, h, head)                   out = s with out[:W] = head, out[W + i] = s[W + i] + h dw[i]
 *
 * Arrays are C-contiguous numpy arrays (float64; indices intp); every index is checked.
 */
#define Py_LIMITED_API 0x030B0000
#include <Python.h>
#include <string.h>

typedef struct {
    Py_buffer view;
    Py_ssize_t n;
    int held;
} Arr;

static int take(PyObject *obj, Arr *a, int writable, char kind, const char *what)
{
    a->held = 0;
    if (PyObject_GetBuffer(obj, &a->view, (writable ? PyBUF_WRITABLE : 0) | PyBUF_FORMAT | PyBUF_C_CONTIGUOUS) < 0) {
        return -1;
    }
    a->held = 1;
    const char *f = a->view.format ? a->view.format : "B";
    if (f[0] == '=' || f[0] == '@' || f[0] == '<') f++;
    int ok = a->view.itemsize == 8 && f[1] == '\0' &&
             (kind == 'd' ? f[0] == 'd' : (f[0] == 'l' || f[0] == 'q' || f[0] == 'n'));
    if (!ok) {
        PyErr_Format(PyExc_TypeError, "%s: expected a contiguous %s array", what,
                     kind == 'd' ? "float64" : "intp");
        PyBuffer_Release(&a->view);
        a->held = 0;
        return -1;
    }
    a->n = a->view.len / 8;
    return 0;
}

static void release(Arr *a, int n)
{
    for (int i = 0; i < n; i++) {
        if (a[i].held) PyBuffer_Release(&a[i].view);
    }
}

#define D(a) ((double *)(a).view.buf)
#define I(a) ((Py_ssize_t *)(a).view.buf)

static PyObject *factors(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    (void)self;
    if (nargs != 5 || !PyTuple_Check(args[0])) {
        PyErr_SetString(PyExc_TypeError, "factors(values: tuple, where, c, nk, out)");
        return NULL;
    }
    Py_ssize_t nv = PyTuple_Size(args[0]);
    double v[16];
    if (nv > 16) {
        PyErr_SetString(PyExc_ValueError, "factors(): at most 16 values");
        return NULL;
    }
    for (Py_ssize_t i = 0; i < nv; i++) {
        v[i] = PyFloat_AsDouble(PyTuple_GetItem(args[0], i));
    }
    if (PyErr_Occurred()) return NULL;
    Arr a[4];
    memset(a, 0, sizeof a);
    if (take(args[1], &a[0], 0, 'i', "where") || take(args[2], &a[1], 0, 'd', "c") ||
        take(args[3], &a[2], 0, 'd', "nk") || take(args[4], &a[3], 1, 'd', "out")) {
        release(a, 4);
        return NULL;
    }
    Py_ssize_t n = a[0].n;
    if (a[1].n != n || a[2].n != n || a[3].n != n) {
        release(a, 4);
        PyErr_SetString(PyExc_ValueError, "factors(): where, c, nk and out must have one length");
        return NULL;
    }
    const Py_ssize_t *where = I(a[0]);
    const double *c = D(a[1]), *nk = D(a[2]);
    double *out = D(a[3]);
    for (Py_ssize_t i = 0; i < n; i++) {
        if (where[i] < 0 || where[i] >= nv) {
            release(a, 4);
            PyErr_SetString(PyExc_IndexError, "factors(): an index of where is out of range");
            return NULL;
        }
    }
    for (Py_ssize_t i = 0; i < n; i++) {
        double t = v[where[i]] - c[i];
        t = t * t;
        out[i] = t * nk[i];
    }
    release(a, 4);
    Py_RETURN_NONE;
}

static PyObject *gather(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    (void)self;
    if (nargs != 3 || !PyTuple_Check(args[2]) || PyTuple_Size(args[2]) < 1 || PyTuple_Size(args[2]) > 8) {
        PyErr_SetString(PyExc_TypeError, "gather(out, e, idx: tuple of 1 to 8 index arrays)");
        return NULL;
    }
    Py_ssize_t k = PyTuple_Size(args[2]);
    Arr a[10];
    memset(a, 0, sizeof a);
    if (take(args[0], &a[0], 1, 'd', "out") || take(args[1], &a[1], 0, 'd', "e")) {
        release(a, 2);
        return NULL;
    }
    Py_ssize_t n = a[0].n, ne = a[1].n;
    for (Py_ssize_t j = 0; j < k; j++) {
        if (take(PyTuple_GetItem(args[2], j), &a[2 + j], 0, 'i', "idx")) {
            release(a, 2 + (int)k);
            return NULL;
        }
        const Py_ssize_t *ix = I(a[2 + j]);
        int bad = a[2 + j].n != n;
        for (Py_ssize_t i = 0; i < n && !bad; i++) bad = ix[i] < 0 || ix[i] >= ne;
        if (bad) {
            release(a, 2 + (int)k);
            PyErr_SetString(PyExc_IndexError, "gather(): an index array is out of range or of another length");
            return NULL;
        }
    }
    double *out = D(a[0]);
    const double *e = D(a[1]);
    const Py_ssize_t *ix0 = I(a[2]);
    for (Py_ssize_t i = 0; i < n; i++) out[i] = e[ix0[i]];
    for (Py_ssize_t j = 1; j < k; j++) {
        const Py_ssize_t *ix = I(a[2 + j]);
        for (Py_ssize_t i = 0; i < n; i++) out[i] = out[i] * e[ix[i]];
    }
    release(a, 2 + (int)k);
    Py_RETURN_NONE;
}

static PyObject *rates(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    (void)self;
    if (nargs != 8) {
        PyErr_SetString(PyExc_TypeError, "rates(out, theta, w, d, g, n1, k1, k3)");
        return NULL;
    }
    Py_ssize_t n1 = PyLong_AsSsize_t(args[5]);
    double k1 = PyFloat_AsDouble(args[6]), k3 = PyFloat_AsDouble(args[7]);
    if (PyErr_Occurred()) return NULL;
    Arr a[5];
    memset(a, 0, sizeof a);
    if (take(args[0], &a[0], 1, 'd', "out") || take(args[1], &a[1], 0, 'd', "theta") ||
        take(args[2], &a[2], 0, 'd', "w") || take(args[3], &a[3], 0, 'd', "d") ||
        take(args[4], &a[4], 0, 'd', "g")) {
        release(a, 5);
        return NULL;
    }
    Py_ssize_t n = a[0].n;
    if (a[1].n != n || a[2].n != n || a[3].n != n || a[4].n != n || n1 < 0 || n1 > n) {
        release(a, 5);
        PyErr_SetString(PyExc_ValueError, "rates(): arrays of one length and 0 <= n1 <= that length expected");
        return NULL;
    }
    double *out = D(a[0]);
    const double *th = D(a[1]), *w = D(a[2]), *d = D(a[3]), *g = D(a[4]);
    for (Py_ssize_t i = 0; i < n; i++) {
        const double kk = i < n1 ? k1 : k3;
        const double t = th[i] * kk;
        const double u = d[i] * w[i];
        out[i] = (t + u) * g[i];
    }
    release(a, 5);
    Py_RETURN_NONE;
}

static PyObject *euler(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    (void)self;
    if (nargs != 5 || !PyTuple_Check(args[4])) {
        PyErr_SetString(PyExc_TypeError, "euler(out, s, dw, h, head: tuple)");
        return NULL;
    }
    double h = PyFloat_AsDouble(args[3]);
    Py_ssize_t W = PyTuple_Size(args[4]);
    if (PyErr_Occurred()) return NULL;
    Arr a[3];
    memset(a, 0, sizeof a);
    if (take(args[0], &a[0], 1, 'd', "out") || take(args[1], &a[1], 0, 'd', "s") ||
        take(args[2], &a[2], 0, 'd', "dw")) {
        release(a, 3);
        return NULL;
    }
    Py_ssize_t n = a[0].n;
    if (a[1].n != n || a[2].n != n - W || W > n) {
        release(a, 3);
        PyErr_SetString(PyExc_ValueError, "euler(): out and s of one length, dw of that length less len(head)");
        return NULL;
    }
    double *out = D(a[0]);
    const double *s = D(a[1]), *dw = D(a[2]);
    for (Py_ssize_t i = 0; i < W; i++) {
        out[i] = PyFloat_AsDouble(PyTuple_GetItem(args[4], i));
    }
    if (PyErr_Occurred()) {
        release(a, 3);
        return NULL;
    }
    for (Py_ssize_t i = 0; i < n - W; i++) {
        const double step = h * dw[i];
        out[W + i] = s[W + i] + step;
    }
    release(a, 3);
    Py_RETURN_NONE;
}

static PyMethodDef methods[] = {
    {"factors", (PyCFunction)(void (*)(void))factors, METH_FASTCALL, "the RBF factors' exponents"},
    {"gather", (PyCFunction)(void (*)(void))gather, METH_FASTCALL, "the RBF basis as products of factors"},
    {"rates", (PyCFunction)(void (*)(void))rates, METH_FASTCALL, "the weights' adaptation rates"},
    {"euler", (PyCFunction)(void (*)(void))euler, METH_FASTCALL, "the state after one Euler step of the weights"},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {PyModuleDef_HEAD_INIT, "_arrays", NULL, -1, methods, NULL, NULL, NULL, NULL};

PyMODINIT_FUNC PyInit__arrays(void) { return PyModule_Create(&module); }
