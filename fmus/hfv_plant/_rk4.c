/* The plant's RK4 horizon (fmus/hfv_plant/model.py, _rk4_steps) in C: the same floating-point
 * operations in the same order, libm's exp/sin/cos as Python's math module calls them, so the
 * result is the same to the bit. Built with -ffp-contract=off -fno-builtin (no fused multiply-add,
 * no sincos): see setup.py.
 *
 * steps(x0, x1, x2, x3, x4, delta_e, Phi, dt, n, c) -> (x0, x1, x2, x3, x4), or None wherever
 * Python's maths would raise (division by zero, exp overflow, sin/cos of an infinity) or a value
 * is not finite: the caller then runs the Python code, which raises or returns as before.
 *
 * outputs(V, h, alpha, gamma, q, delta_e, Phi, c) -> the 11 outputs of model.outputs (the state,
 * theta, T, D, L, Myy, qbar), or None where exp's result is not finite or hs = 0 (Python's code
 * then raises or returns as it does).
 */
#define Py_LIMITED_API 0x030A0000
#include <Python.h>
#include <math.h>

#define NC 26

/* The 26 floats of a PlantCoeffs tuple into c; 0 with an exception set if it is not one. */
static int coefficients(PyObject *t, double *c, const char *who)
{
    if (!PyTuple_Check(t) || PyTuple_Size(t) != NC) {
        PyErr_Format(PyExc_TypeError, "%s(): c must be a PlantCoeffs tuple of 26 floats", who);
        return 0;
    }
    for (int i = 0; i < NC; i++) {
        c[i] = PyFloat_AsDouble(PyTuple_GetItem(t, i));
    }
    return !PyErr_Occurred();
}

static PyObject *steps(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    double x[5], de, Phi, dt, c[NC];
    long n;
    (void)self;
    if (nargs != 10) {
        PyErr_SetString(PyExc_TypeError, "steps() takes 10 arguments (x0..x4, delta_e, Phi, dt, n, c)");
        return NULL;
    }
    for (int i = 0; i < 5; i++) {
        x[i] = PyFloat_AsDouble(args[i]);
    }
    de = PyFloat_AsDouble(args[5]);
    Phi = PyFloat_AsDouble(args[6]);
    dt = PyFloat_AsDouble(args[7]);
    n = PyLong_AsLong(args[8]);
    if (PyErr_Occurred()) {
        return NULL;
    }
    if (!coefficients(args[9], c, "steps")) {
        return NULL;
    }
    const double m = c[0], Iyy = c[1], S = c[2], cbar = c[3], zT = c[4], rho0 = c[5], h0r = c[6],
                 hs = c[7], g = c[8], CL_0 = c[9], CL_a = c[10], CD_0 = c[11], CD_a = c[12],
                 CD_a2 = c[13], CM_0 = c[14], CM_a = c[15], CM_a2 = c[16], CM_de = c[17], b1 = c[18],
                 b2 = c[19], b3 = c[20], b4 = c[21], b5 = c[22], b6 = c[23], b7 = c[24], b8 = c[25];
    if (hs == 0.0 || m == 0.0 || Iyy == 0.0) {
        Py_RETURN_NONE;
    }
    const double half_rho0 = 0.5 * rho0;
    const double tp1 = b1 * Phi + b2, tp2 = b3 * Phi + b4, tp3 = b5 * Phi + b6, tp4 = b7 * Phi + b8;
    const double m_de = CM_de * de;
    const double h2 = 0.5 * dt;
    const double s6 = dt / 6.0;
    double k[4][5], y[5];

    for (long step = 0; step < n; step++) {
        for (int s = 0; s < 4; s++) {
            if (s == 0) {
                for (int i = 0; i < 5; i++) y[i] = x[i];
            } else {
                const double w = s == 3 ? dt : h2;
                for (int i = 0; i < 5; i++) y[i] = x[i] + w * k[s - 1][i];
            }
            const double V = y[0], h = y[1], alpha = y[2], gamma = y[3], q = y[4];
            if (!isfinite(alpha) || !isfinite(gamma) || V == 0.0 || m * V == 0.0) {
                Py_RETURN_NONE;
            }
            const double arg = -(h - h0r) / hs;
            const double e = exp(arg);
            if (!isfinite(e)) {
                Py_RETURN_NONE;
            }
            const double qS = half_rho0 * e * V * V * S;
            const double a2 = alpha * alpha;
            const double T = tp1 * a2 * alpha + tp2 * a2 + tp3 * alpha + tp4;
            const double L = qS * (CL_0 + CL_a * alpha);
            const double sa = sin(alpha), ca = cos(alpha);
            const double sg = sin(gamma);
            const double gd = (L + T * sa) / (m * V) - g * cos(gamma) / V;
            k[s][0] = (T * ca - qS * (CD_a2 * a2 + CD_a * alpha + CD_0)) / m - g * sg;
            k[s][1] = V * sg;
            k[s][2] = q - gd;
            k[s][3] = gd;
            k[s][4] = (zT * T + qS * cbar * (CM_a2 * a2 + CM_a * alpha + CM_0 + m_de)) / Iyy;
        }
        for (int i = 0; i < 5; i++) {
            x[i] = x[i] + s6 * (k[0][i] + 2.0 * (k[1][i] + k[2][i]) + k[3][i]);
        }
    }
    for (int i = 0; i < 5; i++) {
        if (!isfinite(x[i])) {
            Py_RETURN_NONE;
        }
    }
    return Py_BuildValue("(ddddd)", x[0], x[1], x[2], x[3], x[4]);
}

static PyObject *outputs(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    double x[7], c[NC];
    (void)self;
    if (nargs != 8) {
        PyErr_SetString(PyExc_TypeError, "outputs() takes 8 arguments (V, h, alpha, gamma, q, delta_e, Phi, c)");
        return NULL;
    }
    for (int i = 0; i < 7; i++) {
        x[i] = PyFloat_AsDouble(args[i]);
    }
    if (PyErr_Occurred() || !coefficients(args[7], c, "outputs")) {
        return NULL;
    }
    const double V = x[0], h = x[1], alpha = x[2], gamma = x[3], q = x[4], de = x[5], Phi = x[6];
    const double S = c[2], cbar = c[3], zT = c[4], rho0 = c[5], h0r = c[6], hs = c[7], CL_0 = c[9],
                 CL_a = c[10], CD_0 = c[11], CD_a = c[12], CD_a2 = c[13], CM_0 = c[14], CM_a = c[15],
                 CM_a2 = c[16], CM_de = c[17];
    if (hs == 0.0) {
        Py_RETURN_NONE;
    }
    const double e = exp(-(h - h0r) / hs);
    if (!isfinite(e)) {
        Py_RETURN_NONE;
    }
    /* model.state_forces, then model.input_forces */
    const double qbar = 0.5 * rho0 * e * V * V;
    const double qS = qbar * S;
    const double a2 = alpha * alpha;
    const double D = qS * (CD_a2 * a2 + CD_a * alpha + CD_0);
    const double L = qS * (CL_0 + CL_a * alpha);
    const double qSc = qS * cbar, M0 = CM_a2 * a2 + CM_a * alpha + CM_0;
    const double T = ((c[18] * Phi + c[19]) * a2 * alpha + (c[20] * Phi + c[21]) * a2
                      + (c[22] * Phi + c[23]) * alpha + (c[24] * Phi + c[25]));
    const double Myy = zT * T + qSc * (M0 + CM_de * de);
    return Py_BuildValue("(ddddddddddd)", V, h, alpha, gamma, alpha + gamma, q, T, D, L, Myy, qbar);
}

static PyMethodDef methods[] = {
    {"outputs", (PyCFunction)(void (*)(void))outputs, METH_FASTCALL,
     "outputs(V, h, alpha, gamma, q, delta_e, Phi, c): the plant's 11 outputs, or None"},
    {"steps", (PyCFunction)(void (*)(void))steps, METH_FASTCALL,
     "steps(x0, x1, x2, x3, x4, delta_e, Phi, dt, n, c): n RK4 steps of the plant, or None"},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {PyModuleDef_HEAD_INIT, "_rk4", NULL, -1, methods, NULL, NULL, NULL, NULL};

PyMODINIT_FUNC PyInit__rk4(void) { return PyModule_Create(&module); }
