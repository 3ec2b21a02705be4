/* fmi2_host: a minimal FMI 2.0 co-simulation host in plain C (no Python in the host itself).
 *
 * It proves that the three FMUs run outside fmpy and outside this project's master:
 *
 *   fmi2_host run PLANT GNDSC PID [-h STEP] [-t STOP] [-o OUT.csv] [-s INST.VAR=VALUE ...]
 *       Runs the closed loop plant -> gndsc, plant.V -> pid, gndsc.delta_e, pid.Phi -> plant
 *       exactly as `hfv-cosim run` (default "dependency" scheme) does: parameters set after
 *       fmi2Instantiate (gndsc.design = 1, gndsc.switching = true, then -s values), the
 *       values exchanged in initialization mode until no output changes by more than
 *       1e-12 * (1 + |y|), then at every point t = n*STEP: plant outputs read, controller inputs
 *       set, controller outputs read, plant inputs set, plant outputs read again (T and Myy
 *       depend on the inputs), row written, each FMU stepped by STEP.
 *       Writes every Real output (columns INST.VAR, like `hfv-cosim run`) to OUT.csv.
 *   fmi2_host check FMU [FMU ...]
 *       Loads each FMU alone: instantiate, initialize, read outputs, one doStep of 10 ms, read
 *       again, terminate, free. Prints one line per FMU; stops with exit status 2 at the first failure.
 *
 * PLANT, GNDSC, PID, FMU: an unzipped FMU folder, or a .fmu file (extracted with `unzip` into a
 * temporary folder that is removed at the end).
 *
 * pythonfmu's binaries do not link libpython: run this program with
 *   LD_PRELOAD=<libdir>/libpython3.X.so   (and PYTHONPATH to numpy and the other modules the FMUs
 * import when they are not in that Python's base installation); see docs/use_in_other_tools.md
 * (`hfv-cosim doctor` prints both lines).
 *
 * Build: cc -O2 -std=c99 -I hosts/c/fmi2 -o fmi2_host hosts/c/fmi2_host.c -ldl -lm
 * The variables are looked up by name in each modelDescription.xml.
 */
#define _XOPEN_SOURCE 700
#include <dlfcn.h>
#include <errno.h>
#include <limits.h>
#include <math.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>

#include "fmi2Functions.h"

#define MAX_VARS 512

typedef struct {
    char name[128];
    unsigned vr;
    char causality[32];
    char type[16]; /* Real, Integer, Boolean, String, Enumeration */
} Var;

typedef struct {
    const char *inst;         /* instance name */
    char dir[PATH_MAX];       /* unzipped folder */
    char tmpdir[PATH_MAX];    /* non-empty: extracted here, removed at the end */
    char guid[128];
    char model[128];          /* modelIdentifier */
    Var vars[MAX_VARS];
    int nvars;
    unsigned out_vr[MAX_VARS]; /* Real outputs, in model description order */
    int nout;
    double *out;              /* last values read */
    void *lib;
    fmi2Component c;
    fmi2InstantiateTYPE *instantiate;
    fmi2FreeInstanceTYPE *freeInstance;
    fmi2SetupExperimentTYPE *setupExperiment;
    fmi2EnterInitializationModeTYPE *enterInit;
    fmi2ExitInitializationModeTYPE *exitInit;
    fmi2TerminateTYPE *terminate;
    fmi2GetRealTYPE *getReal;
    fmi2SetRealTYPE *setReal;
    fmi2SetIntegerTYPE *setInteger;
    fmi2SetBooleanTYPE *setBoolean;
    fmi2DoStepTYPE *doStep;
} Fmu;

static int verbose = 0;
static const char *status_names[] = {"ok", "warning", "discard", "error", "fatal", "pending"};

static Fmu *opened[80]; /* for removing extracted folders on every way out */
static int nopened = 0;
static void remove_extracted(Fmu *m);

/* End the process: remove the extracted folders, flush, exit normally (the loaded libraries' exit
 * handlers run). pythonfmu 0.7.0's binary releases its static `pyState` (a std::shared_ptr) twice at
 * exit, as a C++ static and again in its ELF destructor `finalizePythonInterpreter`; the FMUs
 * compensate for that themselves (fmus/common/entry_support.py), so a plain exit is clean.
 * FMI2_HOST_QUICK_EXIT=1 ends with _exit instead, without those handlers. */
static void finish(int status) {
    for (int i = 0; i < nopened; i++) remove_extracted(opened[i]);
    fflush(NULL);
    if (getenv("FMI2_HOST_QUICK_EXIT")) _exit(status);
    exit(status);
}

static void die(const char *fmt, ...) {
    va_list ap;
    va_start(ap, fmt);
    fputs("fmi2_host: error: ", stderr);
    vfprintf(stderr, fmt, ap);
    fputc('\n', stderr);
    va_end(ap);
    finish(2);
}

/* pythonfmu passes the finished message (no format arguments): print it as it is */
static void logger(fmi2ComponentEnvironment env, fmi2String instance, fmi2Status status,
                   fmi2String category, fmi2String message, ...) {
    (void)env;
    if (status == fmi2OK && !verbose) return;
    fprintf(stderr, "[%s] %s (%s): %s\n", (unsigned)status < 6 ? status_names[status] : "?",
            instance ? instance : "?", category ? category : "", message ? message : "");
}

static const fmi2CallbackFunctions callbacks = {logger, calloc, free, NULL, NULL};

/* ---- model description (the few attributes needed, read without an XML library) ---------- */
static char *read_file(const char *path) {
    FILE *f = fopen(path, "rb");
    if (!f) return NULL;
    fseek(f, 0, SEEK_END);
    long n = ftell(f);
    fseek(f, 0, SEEK_SET);
    char *buf = malloc((size_t)n + 1);
    if (!buf || fread(buf, 1, (size_t)n, f) != (size_t)n) { fclose(f); free(buf); return NULL; }
    buf[n] = 0;
    fclose(f);
    return buf;
}

/* the value of attribute `attr` in the tag [tag, end); 0 when absent */
static int attribute(const char *tag, const char *end, const char *attr, char *out, size_t size) {
    char key[64];
    snprintf(key, sizeof key, " %s=\"", attr);
    const char *hit = strstr(tag, key);
    if (!hit || hit >= end) return 0;
    const char *v = hit + strlen(key);
    const char *q = strchr(v, '"');
    if (!q || q > end) return 0;
    size_t n = (size_t)(q - v);
    if (n >= size) n = size - 1;
    memcpy(out, v, n);
    out[n] = 0;
    return 1;
}

static void read_model_description(Fmu *m) {
    char path[PATH_MAX + 32];
    snprintf(path, sizeof path, "%s/modelDescription.xml", m->dir);
    char *xml = read_file(path);
    if (!xml) die("%s: cannot read %s (%s)", m->inst, path, strerror(errno));
    const char *root = strstr(xml, "<fmiModelDescription");
    if (!root) die("%s: %s has no <fmiModelDescription>", m->inst, path);
    const char *root_end = strchr(root, '>');
    char version[16] = "";
    attribute(root, root_end, "fmiVersion", version, sizeof version);
    if (strcmp(version, "2.0") != 0) die("%s: %s: fmiVersion \"%s\", expected \"2.0\"", m->inst, path, version);
    if (!attribute(root, root_end, "guid", m->guid, sizeof m->guid)) die("%s: %s has no guid", m->inst, path);
    const char *cs = strstr(xml, "<CoSimulation");
    if (!cs || !attribute(cs, strchr(cs, '>'), "modelIdentifier", m->model, sizeof m->model))
        die("%s: %s declares no <CoSimulation modelIdentifier=...>", m->inst, path);
    m->nvars = m->nout = 0;
    for (const char *p = strstr(xml, "<ScalarVariable"); p; p = strstr(p + 1, "<ScalarVariable")) {
        if (m->nvars == MAX_VARS) die("%s: more than %d variables", m->inst, MAX_VARS);
        Var *v = &m->vars[m->nvars];
        const char *tag_end = strchr(p, '>');
        char vr[32] = "";
        if (!attribute(p, tag_end, "name", v->name, sizeof v->name) ||
            !attribute(p, tag_end, "valueReference", vr, sizeof vr))
            die("%s: %s: a ScalarVariable without name or valueReference", m->inst, path);
        v->vr = (unsigned)strtoul(vr, NULL, 10);
        if (!attribute(p, tag_end, "causality", v->causality, sizeof v->causality))
            strcpy(v->causality, "local");
        const char *t = tag_end + 1;
        while (*t && *t != '<') t++;
        size_t k = 0;
        for (t++; *t && *t != ' ' && *t != '/' && *t != '>' && k + 1 < sizeof v->type; t++) v->type[k++] = *t;
        v->type[k] = 0;
        if (strcmp(v->causality, "output") == 0 && strcmp(v->type, "Real") == 0) m->out_vr[m->nout++] = v->vr;
        m->nvars++;
    }
    free(xml);
    m->out = calloc((size_t)(m->nout ? m->nout : 1), sizeof(double));
}

static const Var *var(const Fmu *m, const char *name) {
    for (int i = 0; i < m->nvars; i++)
        if (strcmp(m->vars[i].name, name) == 0) return &m->vars[i];
    die("%s (%s): no variable '%s' in its model description", m->inst, m->model, name);
    return NULL;
}

/* index of a Real output among m->out */
static int out_index(const Fmu *m, const char *name) {
    const Var *v = var(m, name);
    for (int i = 0; i < m->nout; i++)
        if (m->out_vr[i] == v->vr && strcmp(v->causality, "output") == 0) return i;
    die("%s (%s): '%s' is not a Real output", m->inst, m->model, name);
    return -1;
}

/* ---- loading ------------------------------------------------------------------------------ */
static void open_fmu(Fmu *m, const char *inst, const char *where) {
    memset(m, 0, sizeof *m);
    m->inst = inst;
    if (nopened < 80) opened[nopened++] = m;
    size_t n = strlen(where);
    if (n > 4 && strcmp(where + n - 4, ".fmu") == 0) {
        char abs[PATH_MAX], cmd[3 * PATH_MAX];
        if (!realpath(where, abs)) die("%s: FMU file %s not found", inst, where);
        snprintf(m->tmpdir, sizeof m->tmpdir, "/tmp/fmi2_host_%s_XXXXXX", inst);
        if (!mkdtemp(m->tmpdir)) die("%s: cannot create a temporary folder (%s)", inst, strerror(errno));
        snprintf(cmd, sizeof cmd, "unzip -q -o '%s' -d '%s'", abs, m->tmpdir);
        if (system(cmd) != 0) die("%s: cannot extract %s with `unzip` (is it installed? or give the unzipped folder)", inst, where);
        snprintf(m->dir, sizeof m->dir, "%s", m->tmpdir);
    } else if (!realpath(where, m->dir)) {
        die("%s: FMU folder %s not found", inst, where);
    }
    read_model_description(m);
    char so[PATH_MAX + 300];
    snprintf(so, sizeof so, "%s/binaries/linux64/%s.so", m->dir, m->model);
    m->lib = dlopen(so, RTLD_NOW | RTLD_LOCAL);
    if (!m->lib) {
        const char *e = dlerror();
        if (e && strstr(e, "undefined symbol: _Py"))
            die("%s: cannot load %s: %s (pythonfmu's binary needs libpython: set LD_PRELOAD=<libdir>/libpython3.X.so)", inst, so, e);
        die("%s: cannot load %s: %s", inst, so, e ? e : "?");
    }
#define LOAD(field, sym) do { *(void **)(&m->field) = dlsym(m->lib, sym); \
        if (!m->field) die("%s: %s does not export %s", inst, so, sym); } while (0)
    LOAD(instantiate, "fmi2Instantiate");
    LOAD(freeInstance, "fmi2FreeInstance");
    LOAD(setupExperiment, "fmi2SetupExperiment");
    LOAD(enterInit, "fmi2EnterInitializationMode");
    LOAD(exitInit, "fmi2ExitInitializationMode");
    LOAD(terminate, "fmi2Terminate");
    LOAD(getReal, "fmi2GetReal");
    LOAD(setReal, "fmi2SetReal");
    LOAD(setInteger, "fmi2SetInteger");
    LOAD(setBoolean, "fmi2SetBoolean");
    LOAD(doStep, "fmi2DoStep");
#undef LOAD
}

static void check(const Fmu *m, fmi2Status st, const char *what, double t) {
    if (st > fmi2Warning)
        die("%s (%s): %s at t = %.10g s returned %s", m->inst, m->model, what, t,
            (unsigned)st < 6 ? status_names[st] : "an unknown status");
}

static void instantiate(Fmu *m) {
    char uri[PATH_MAX + 32];
    snprintf(uri, sizeof uri, "file://%s/resources", m->dir);
    m->c = m->instantiate(m->inst, fmi2CoSimulation, m->guid, uri, &callbacks, fmi2False, fmi2True);
    if (!m->c) die("%s (%s): fmi2Instantiate returned NULL (see the messages above)", m->inst, m->model);
}

static void set_value(Fmu *m, const char *name, const char *text) {
    const Var *v = var(m, name);
    fmi2ValueReference vr = v->vr;
    char *end;
    if (strcmp(v->type, "Real") == 0) {
        double x = strtod(text, &end);
        if (*end) die("%s.%s = %s: expected a number", m->inst, name, text);
        check(m, m->setReal(m->c, &vr, 1, &x), "fmi2SetReal", 0.0);
    } else if (strcmp(v->type, "Integer") == 0 || strcmp(v->type, "Enumeration") == 0) {
        long x = strtol(text, &end, 10);
        if (*end) die("%s.%s = %s: expected an integer", m->inst, name, text);
        fmi2Integer i = (fmi2Integer)x;
        check(m, m->setInteger(m->c, &vr, 1, &i), "fmi2SetInteger", 0.0);
    } else if (strcmp(v->type, "Boolean") == 0) {
        fmi2Boolean b;
        if (!strcmp(text, "true") || !strcmp(text, "1")) b = fmi2True;
        else if (!strcmp(text, "false") || !strcmp(text, "0")) b = fmi2False;
        else die("%s.%s = %s: expected true or false", m->inst, name, text);
        check(m, m->setBoolean(m->c, &vr, 1, &b), "fmi2SetBoolean", 0.0);
    } else {
        die("%s.%s: type %s cannot be set here", m->inst, name, v->type);
    }
}

static void get_outputs(Fmu *m, double t) {
    if (m->nout) check(m, m->getReal(m->c, m->out_vr, (size_t)m->nout, m->out), "fmi2GetReal", t);
}

static void release(Fmu *m) {
    if (m->c) {
        m->terminate(m->c);
        m->freeInstance(m->c);
        m->c = NULL;
    }
    free(m->out);
    m->out = NULL;
}

/* remove a folder this program extracted, once nothing loaded from it can run again */
static void remove_extracted(Fmu *m) {
    if (m->tmpdir[0]) {
        char cmd[PATH_MAX + 16];
        snprintf(cmd, sizeof cmd, "rm -rf '%s'", m->tmpdir);
        if (system(cmd) != 0) fprintf(stderr, "fmi2_host: could not remove %s\n", m->tmpdir);
        m->tmpdir[0] = 0;
    }
}

/* Unload the binaries in reverse order of loading, after every instance was freed: the first
 * pythonfmu binary loaded started the embedded interpreter and finalizes it when unloaded, so it
 * goes last (and no interpreter is started twice in one process: numpy cannot be re-imported). */
static void unload(Fmu *f, int n) {
    for (int i = n - 1; i >= 0; i--)
        if (f[i].lib) { dlclose(f[i].lib); f[i].lib = NULL; }
    for (int i = 0; i < n; i++) remove_extracted(&f[i]);
}

/* ---- the closed loop ---------------------------------------------------------------------- */
enum { PLANT, GNDSC, PID, NFMU };

typedef struct {    /* one connection: src output -> dst input */
    int src; int src_out;
    int dst; fmi2ValueReference dst_vr;
} Link;

static Link links[8];
static int nlinks = 0;

static void link_vars(Fmu *f, int src, const char *out, int dst, const char *in) {
    const Var *v = var(&f[dst], in);
    if (strcmp(v->causality, "input") != 0) die("%s.%s is not an input", f[dst].inst, in);
    links[nlinks++] = (Link){src, out_index(&f[src], out), dst, v->vr};
}

/* set every connected input of `dst` from the values read (one fmi2SetReal) */
static void set_inputs(Fmu *f, int dst, double t) {
    fmi2ValueReference vr[8];
    double x[8];
    size_t n = 0;
    for (int k = 0; k < nlinks; k++)
        if (links[k].dst == dst) { vr[n] = links[k].dst_vr; x[n] = f[links[k].src].out[links[k].src_out]; n++; }
    if (n) check(&f[dst], f[dst].setReal(f[dst].c, vr, n, x), "fmi2SetReal", t);
}

/* Dependency order (ModelStructure): the plant's states have no direct feedthrough, so they are
 * read first; the controllers' outputs depend on their inputs, so they are read after those were
 * set. The plant's diagnostic outputs T and Myy depend on its inputs Phi and delta_e: the plant is
 * read again after its inputs were set (its states read the same values again). */
static void exchange(Fmu *f, double t) {
    get_outputs(&f[PLANT], t);
    set_inputs(f, GNDSC, t);
    set_inputs(f, PID, t);
    get_outputs(&f[GNDSC], t);
    get_outputs(&f[PID], t);
    set_inputs(f, PLANT, t);
    get_outputs(&f[PLANT], t);
}

static int cmd_run(int argc, char **argv) {
    const char *paths[NFMU] = {0}, *out = "fmi2_host.csv";
    const char *sets[64];
    int nsets = 0, npaths = 0;
    double h = 0.01, stop = 10.0;
    for (int i = 0; i < argc; i++) {
        const char *a = argv[i];
        if (!strcmp(a, "-h") && i + 1 < argc) h = atof(argv[++i]);
        else if (!strcmp(a, "-t") && i + 1 < argc) stop = atof(argv[++i]);
        else if (!strcmp(a, "-o") && i + 1 < argc) out = argv[++i];
        else if (!strcmp(a, "-s") && i + 1 < argc && nsets < 64) sets[nsets++] = argv[++i];
        else if (!strcmp(a, "-v")) verbose = 1;
        else if (a[0] == '-') die("run: unknown option %s", a);
        else if (npaths < NFMU) paths[npaths++] = a;
        else die("run: expected three FMUs (plant, gndsc, pid), got more");
    }
    if (npaths != NFMU) die("run: expected three FMUs: PLANT GNDSC PID (HfvPlant, GndscController, VelocityPid)");
    if (!(h > 0 && isfinite(h))) die("run: step -h %g: expected a finite value > 0", h);
    long N = lround(stop / h);
    if (N < 1 || fabs(N * h - stop) > 1e-9 * stop) die("run: stop time -t %g is not a whole number of steps of %g s", stop, h);

    static Fmu f[NFMU];
    static const char *names[NFMU] = {"plant", "gndsc", "pid"};
    for (int i = 0; i < NFMU; i++) open_fmu(&f[i], names[i], paths[i]);
    static const char *meas[] = {"V", "h", "gamma", "theta", "q"};
    for (int k = 0; k < 5; k++) link_vars(f, PLANT, meas[k], GNDSC, meas[k]);
    link_vars(f, PLANT, "V", PID, "V");
    link_vars(f, GNDSC, "delta_e", PLANT, "delta_e");
    link_vars(f, PID, "Phi", PLANT, "Phi");

    for (int i = 0; i < NFMU; i++) instantiate(&f[i]);
    /* the parameter bindings of the shipped SystemStructure.ssd, then -s values */
    set_value(&f[GNDSC], "design", "1");
    set_value(&f[GNDSC], "switching", "true");
    for (int k = 0; k < nsets; k++) {
        char buf[256];
        snprintf(buf, sizeof buf, "%s", sets[k]);
        char *dot = strchr(buf, '.'), *eq = strchr(buf, '=');
        if (!dot || !eq || eq < dot) die("-s %s: expected INSTANCE.VAR=VALUE", sets[k]);
        *dot = *eq = 0;
        int i = 0;
        while (i < NFMU && strcmp(names[i], buf) != 0) i++;
        if (i == NFMU) die("-s %s: instance '%s' is not plant, gndsc or pid", sets[k], buf);
        set_value(&f[i], dot + 1, eq + 1);
    }
    for (int i = 0; i < NFMU; i++) {
        check(&f[i], f[i].setupExperiment(f[i].c, fmi2False, 0.0, 0.0, fmi2True, stop), "fmi2SetupExperiment", 0.0);
        check(&f[i], f[i].enterInit(f[i].c), "fmi2EnterInitializationMode", 0.0);
    }
    /* initialization: sweeps until the outputs are consistent (as cosim.algorithm.initialize) */
    int total = 0;
    for (int i = 0; i < NFMU; i++) total += f[i].nout;
    double *prev = calloc((size_t)total, sizeof(double));
    int sweep, converged = 0;
    for (sweep = 1; sweep <= 100 && !converged; sweep++) {
        exchange(f, 0.0);
        int ok = sweep > 1;
        for (int i = 0, k = 0; i < NFMU; i++)
            for (int j = 0; j < f[i].nout; j++, k++) {
                double y = f[i].out[j];
                if (!(fabs(y - prev[k]) <= 1e-12 * (1.0 + fabs(y)))) ok = 0;
                prev[k] = y;
            }
        converged = ok;
    }
    if (!converged) die("initialization did not converge in 100 sweeps");
    free(prev);
    for (int i = 0; i < NFMU; i++) check(&f[i], f[i].exitInit(f[i].c), "fmi2ExitInitializationMode", 0.0);

    FILE *csv = fopen(out, "w");
    if (!csv) die("cannot write %s (%s)", out, strerror(errno));
    fputs("time", csv);
    for (int i = 0; i < NFMU; i++)
        for (int j = 0; j < f[i].nout; j++)
            for (int v = 0; v < f[i].nvars; v++)
                if (f[i].vars[v].vr == f[i].out_vr[j] && !strcmp(f[i].vars[v].causality, "output")) {
                    fprintf(csv, ",%s.%s", f[i].inst, f[i].vars[v].name);
                    break;
                }
    fputc('\n', csv);
    for (long n = 0; n <= N; n++) {
        double t = n * h;
        exchange(f, t);
        fprintf(csv, "%.17g", t);
        for (int i = 0; i < NFMU; i++)
            for (int j = 0; j < f[i].nout; j++) fprintf(csv, ",%.17g", f[i].out[j]);
        fputc('\n', csv);
        if (n == N) break;
        for (int i = 0; i < NFMU; i++) check(&f[i], f[i].doStep(f[i].c, t, h, fmi2True), "fmi2DoStep", t);
    }
    if (fclose(csv) != 0) die("cannot write %s", out);
    for (int i = 0; i < NFMU; i++) release(&f[i]);
    unload(f, NFMU);
    fprintf(stderr, "fmi2_host: %ld steps of %g s, %d initialization sweeps -> %s\n", N, h, sweep - 1, out);
    return 0;
}

/* ---- check: each FMU alone ---------------------------------------------------------------- */
static int cmd_check(int argc, char **argv) {
    if (argc < 1) die("check: expected one or more FMUs");
    static Fmu loaded[64];
    int n = 0;
    for (int i = 0; i < argc; i++) {
        if (!strcmp(argv[i], "-v")) { verbose = 1; continue; }
        if (n == 64) die("check: at most 64 FMUs");
        Fmu *mp = &loaded[n++];
        open_fmu(mp, "check", argv[i]);
        Fmu *m = mp;
        instantiate(m);
        check(m, m->setupExperiment(m->c, fmi2False, 0.0, 0.0, fmi2False, 0.0), "fmi2SetupExperiment", 0.0);
        check(m, m->enterInit(m->c), "fmi2EnterInitializationMode", 0.0);
        check(m, m->exitInit(m->c), "fmi2ExitInitializationMode", 0.0);
        get_outputs(m, 0.0);
        check(m, m->doStep(m->c, 0.0, 0.01, fmi2True), "fmi2DoStep", 0.0);
        get_outputs(m, 0.01);
        for (int j = 0; j < m->nout; j++)
            if (!isfinite(m->out[j])) die("%s: output %d is not finite after one step", m->model, j);
        printf("ok %s: loaded, instantiated, stepped 0.01 s, freed (%d Real outputs)\n", m->model, m->nout);
        fflush(stdout);
        release(m);
    }
    unload(loaded, n);
    return 0;
}

int main(int argc, char **argv) {
    if (argc >= 2 && !strcmp(argv[1], "run")) finish(cmd_run(argc - 2, argv + 2));
    if (argc >= 2 && !strcmp(argv[1], "check")) finish(cmd_check(argc - 2, argv + 2));
    fprintf(stderr, "usage: fmi2_host run PLANT GNDSC PID [-h STEP] [-t STOP] [-o OUT.csv] [-s INST.VAR=VALUE]... [-v]\n"
                    "       fmi2_host check FMU [FMU ...]\n"
                    "(each FMU: a .fmu file or its unzipped folder)\n");
    return 2;
}
