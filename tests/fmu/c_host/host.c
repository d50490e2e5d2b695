/* A plain C FMI 2.0 co-simulation host, the way C/C++ tools load an FMU: dlopen of the
 * binary (RTLD_NOW | RTLD_LOCAL), functions by dlsym, nothing else in the process.
 * Compiled by the tests with `cc`, run under `env -i` (no PATH, no PYTHONPATH, no venv).
 *
 *   host loop PLANT_DIR PLANT_ID CTRL_DIR CTRL_ID STEPS VRS...
 *       plant + controller closed loop at 1 ms (controller first, then plant) towards a
 *       constant desired eta_d = 0.1 (every element), then a NaN in the plant's tau[1]:
 *       prints the trajectory's end and the refusal; VRS: plant eta, plant eta_dot, plant
 *       tau, ctrl eta, ctrl eta_dot, ctrl tau, ctrl eta_d as comma-separated value
 *       references.
 *   host misuse CASE DIR ID PARAM_VR INT_VR OUTPUT_VR INPUT_VR
 *       one wrong call (see `cases` below) on a fresh instance: prints its status and
 *       every logged message, then frees what it can and exits 0.
 *   host save DIR ID STEPS FILE
 *       STEPS steps of 1 ms with zero inputs, then the state serialised into FILE.
 *   host restore DIR ID FILE
 *       a fresh, initialised instance given the bytes of FILE: prints the status of
 *       fmi2DeSerializeFMUstate (and of fmi2SetFMUstate when it succeeded), then steps
 *       once and prints that status: the host goes on either way.
 *   host mixed DIR ID RES_DIR
 *       DIR's binary and GUID with RES_DIR's resources (files of two FMUs mixed up).
 *   host bench DIR ID SET_VRS GET_VRS N
 *       the cost of fmi2SetReal and fmi2GetReal in the runtime itself: N calls each in
 *       step mode with the given value references, timed with the monotonic clock;
 *       prints "set <n> values: <ns> ns/call" and the same for get (used by make bench).
 * Every logged message is printed as "log <instance> <status> <category>: <text>".
 * Instances get the GUID of DIR/modelDescription.xml, as any importer passes it.
 */
#include <dlfcn.h>
#include <math.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

typedef void *fmi2Component;
typedef unsigned int fmi2ValueReference;
typedef int fmi2Status;
typedef void (*Logger)(void *, const char *, int, const char *, const char *, ...);
typedef struct {
    Logger logger;
    void *(*allocateMemory)(size_t, size_t);
    void (*freeMemory)(void *);
    void (*stepFinished)(void *, int);
    void *env;
} Callbacks;

typedef fmi2Component (*Instantiate)(const char *, int, const char *, const char *,
                                     const Callbacks *, int, int);
typedef fmi2Status (*Setup)(fmi2Component, int, double, double, int, double);
typedef fmi2Status (*Mode)(fmi2Component);
typedef void (*Free)(fmi2Component);
typedef fmi2Status (*RealIO)(fmi2Component, const fmi2ValueReference *, size_t, double *);
typedef fmi2Status (*IntIO)(fmi2Component, const fmi2ValueReference *, size_t, int *);
typedef fmi2Status (*Step)(fmi2Component, double, double, int);
typedef fmi2Status (*GetState)(fmi2Component, void **);
typedef fmi2Status (*SetState)(fmi2Component, void *);
typedef fmi2Status (*FreeState)(fmi2Component, void **);
typedef fmi2Status (*StateSize)(fmi2Component, void *, size_t *);
typedef fmi2Status (*Serialize)(fmi2Component, void *, char *, size_t);
typedef fmi2Status (*Deserialize)(fmi2Component, const char *, size_t, void **);
typedef fmi2Status (*Status)(fmi2Component, int, int *);
typedef fmi2Status (*Cancel)(fmi2Component);
typedef fmi2Status (*Deriv)(fmi2Component, const fmi2ValueReference *, size_t,
                            const fmi2ValueReference *, size_t, const double *, double *);

static int logged = 0;

static void logger(void *env, const char *name, int status, const char *cat,
                   const char *fmt, ...) {
    (void)env;
    char buf[4096];
    va_list ap;
    va_start(ap, fmt);
    vsnprintf(buf, sizeof buf, fmt, ap);
    va_end(ap);
    printf("log %s %d %s: %s\n", name, status, cat ? cat : "", buf);
    fflush(stdout);
    logged++;
}

static void *calloc_cb(size_t n, size_t s) { return calloc(n, s); }

static Callbacks callbacks = {logger, calloc_cb, free, NULL, NULL};

typedef struct {
    void *lib;
    Instantiate instantiate;
    Setup setup;
    Mode enter, exit_, terminate, reset;
    Free free_;
    RealIO get_real, set_real;
    IntIO get_int, set_int;
    Step do_step;
    GetState get_state;
    SetState set_state;
    FreeState free_state;
    StateSize state_size;
    Serialize serialize;
    Deserialize deserialize;
    Status get_status;
    Cancel cancel;
    Deriv dir_deriv;
    IntIO get_bool;
} Api;

static void *sym(void *lib, const char *name) {
    void *f = dlsym(lib, name);
    if (!f) {
        printf("missing symbol %s\n", name);
        exit(3);
    }
    return f;
}

static void load(Api *a, const char *dir, const char *id) {
    char path[4096];
    snprintf(path, sizeof path, "%s/binaries/linux64/%s.so", dir, id);
    a->lib = dlopen(path, RTLD_NOW | RTLD_LOCAL);
    if (!a->lib) {
        printf("dlopen failed: %s\n", dlerror());
        exit(4);
    }
    a->instantiate = (Instantiate)sym(a->lib, "fmi2Instantiate");
    a->setup = (Setup)sym(a->lib, "fmi2SetupExperiment");
    a->enter = (Mode)sym(a->lib, "fmi2EnterInitializationMode");
    a->exit_ = (Mode)sym(a->lib, "fmi2ExitInitializationMode");
    a->terminate = (Mode)sym(a->lib, "fmi2Terminate");
    a->reset = (Mode)sym(a->lib, "fmi2Reset");
    a->free_ = (Free)sym(a->lib, "fmi2FreeInstance");
    a->get_real = (RealIO)sym(a->lib, "fmi2GetReal");
    a->set_real = (RealIO)sym(a->lib, "fmi2SetReal");
    a->get_int = (IntIO)sym(a->lib, "fmi2GetInteger");
    a->set_int = (IntIO)sym(a->lib, "fmi2SetInteger");
    a->do_step = (Step)sym(a->lib, "fmi2DoStep");
    a->get_state = (GetState)sym(a->lib, "fmi2GetFMUstate");
    a->set_state = (SetState)sym(a->lib, "fmi2SetFMUstate");
    a->free_state = (FreeState)sym(a->lib, "fmi2FreeFMUstate");
    a->state_size = (StateSize)sym(a->lib, "fmi2SerializedFMUstateSize");
    a->serialize = (Serialize)sym(a->lib, "fmi2SerializeFMUstate");
    a->deserialize = (Deserialize)sym(a->lib, "fmi2DeSerializeFMUstate");
    a->get_status = (Status)sym(a->lib, "fmi2GetStatus");
    a->cancel = (Cancel)sym(a->lib, "fmi2CancelStep");
    a->dir_deriv = (Deriv)sym(a->lib, "fmi2GetDirectionalDerivative");
    a->get_bool = (IntIO)sym(a->lib, "fmi2GetBoolean");
}

/* The guid attribute of DIR/modelDescription.xml ("" if none). */
static void read_guid(const char *dir, char *out, size_t size) {
    char path[4200], buf[4096] = {0};
    snprintf(path, sizeof path, "%s/modelDescription.xml", dir);
    out[0] = 0;
    FILE *f = fopen(path, "r");
    if (!f) return;
    size_t n = fread(buf, 1, sizeof buf - 1, f);
    fclose(f);
    buf[n] = 0;
    char *g = strstr(buf, " guid=\"");
    if (!g) return;
    g += 7;
    char *e = strchr(g, '"');
    if (!e || (size_t)(e - g) >= size) return;
    memcpy(out, g, (size_t)(e - g));
    out[e - g] = 0;
}

static fmi2Component make_with(Api *a, const char *dir, const char *res, const char *name,
                               int type) {
    char uri[4200], guid[256];
    snprintf(uri, sizeof uri, "file://%s/resources", res);
    read_guid(dir, guid, sizeof guid);
    fmi2Component c = a->instantiate(name, type, guid, uri, &callbacks, 0, 0);
    if (!c) printf("instantiate %s: NULL\n", name);
    return c;
}

static fmi2Component make(Api *a, const char *dir, const char *name, int type) {
    return make_with(a, dir, dir, name, type);
}

static size_t parse_vrs(const char *s, fmi2ValueReference *out) {
    size_t n = 0;
    char *copy = strdup(s), *tok = strtok(copy, ",");
    while (tok) {
        out[n++] = (fmi2ValueReference)strtoul(tok, NULL, 10);
        tok = strtok(NULL, ",");
    }
    free(copy);
    return n;
}

static int loop(char **argv) {
    Api p, k;
    load(&p, argv[2], argv[3]);
    load(&k, argv[4], argv[5]);
    int steps = atoi(argv[6]);
    fmi2ValueReference v[7][32];
    size_t n[7];
    for (int i = 0; i < 7; i++) n[i] = parse_vrs(argv[7 + i], v[i]);
    fmi2Component plant = make(&p, argv[2], "plant", 1), ctrl = make(&k, argv[4], "ctrl", 1);
    if (!plant || !ctrl) return 1;
    fmi2Component cs[2] = {plant, ctrl};
    Api *as[2] = {&p, &k};
    double eta[32] = {0}, deta[32] = {0}, tau[32] = {0};
    for (int i = 0; i < 2; i++) {
        if (as[i]->setup(cs[i], 0, 0.0, 0.0, 0, 0.0) || as[i]->enter(cs[i])) return 1;
    }
    double eta_d[32];
    for (size_t i = 0; i < n[6]; i++) eta_d[i] = 0.1;
    if (k.set_real(ctrl, v[6], n[6], eta_d)) return 1;
    if (p.exit_(plant)) return 1;
    p.get_real(plant, v[0], n[0], eta);
    p.get_real(plant, v[1], n[1], deta);
    k.set_real(ctrl, v[3], n[3], eta);
    k.set_real(ctrl, v[4], n[4], deta);
    if (k.exit_(ctrl)) return 1;
    const double h = 1e-3;
    for (int m = 0; m < steps; m++) {
        double t = m * h;
        p.get_real(plant, v[0], n[0], eta);
        p.get_real(plant, v[1], n[1], deta);
        k.set_real(ctrl, v[3], n[3], eta);
        k.set_real(ctrl, v[4], n[4], deta);
        if (k.do_step(ctrl, t, h, 1)) { printf("ctrl step %d failed\n", m); return 1; }
        k.get_real(ctrl, v[5], n[5], tau);
        p.set_real(plant, v[2], n[2], tau);
        if (p.do_step(plant, t, h, 1)) { printf("plant step %d failed\n", m); return 1; }
    }
    p.get_real(plant, v[0], n[0], eta);
    printf("steps %d t %.3f eta", steps, steps * h);
    for (size_t i = 0; i < n[0]; i++) printf(" %.17g", eta[i]);
    printf("\ntau");
    for (size_t i = 0; i < n[5]; i++) printf(" %.17g", tau[i]);
    printf("\n");
    tau[0] = NAN;
    p.set_real(plant, v[2], n[2], tau);
    int s = p.do_step(plant, steps * h, h, 1);
    printf("nan input: doStep status %d\n", s);
    p.terminate(plant);
    k.terminate(ctrl);
    p.free_(plant);
    k.free_(ctrl);
    printf("done, %d messages logged\n", logged);
    return 0;
}

static int init(Api *a, fmi2Component c) {
    return a->setup(c, 0, 0.0, 0.0, 0, 0.0) || a->enter(c) || a->exit_(c);
}

/* One wrong call; returns its status (or -1 for a call with no status). */
static int misuse(Api *a, const char *dir, const char *which, fmi2ValueReference par,
                  fmi2ValueReference ivr, fmi2ValueReference out, fmi2ValueReference in) {
    double x = 0.0, xs[2] = {0.0, 0.0};
    int i = 0;
    fmi2ValueReference bad = 999999, vrs[2] = {in, in};
    void *st = NULL;
    char junk[64] = {0};
    if (!strcmp(which, "model_exchange")) {
        fmi2Component c = make(a, dir, "me", 0);
        return c ? 0 : 3;
    }
    if (!strcmp(which, "unknown_fmu_type")) {
        fmi2Component c = make(a, dir, "t7", 7);
        return c ? 0 : 3;
    }
    if (!strcmp(which, "wrong_guid")) {
        char uri[4200];
        snprintf(uri, sizeof uri, "file://%s/resources", dir);
        fmi2Component c = a->instantiate("guid", 1, "not-this-guid", uri, &callbacks, 0, 0);
        return c ? 0 : 3;
    }
    if (!strcmp(which, "bad_resource_uri")) {
        fmi2Component c = a->instantiate("uri", 1, "", "http://example/resources", &callbacks,
                                         0, 0);
        return c ? 0 : 3;
    }
    fmi2Component c = make(a, dir, "m", 1);      /* a host has made an instance before */
    if (!c) return 99;
    if (!strcmp(which, "null_instance_step")) return a->do_step(NULL, 0.0, 1e-3, 1);
    if (!strcmp(which, "null_instance_get")) return a->get_real(NULL, &in, 1, &x);
#define CASE(name) if (!strcmp(which, name))
    CASE("get_before_init") return a->get_real(c, &out, 1, &x);
    CASE("step_before_init") return a->do_step(c, 0.0, 1e-3, 1);
    CASE("exit_without_enter") { a->setup(c, 0, 0.0, 0.0, 0, 0.0); return a->exit_(c); }
    CASE("enter_twice") { a->setup(c, 0, 0.0, 0.0, 0, 0.0); a->enter(c); return a->enter(c); }
    CASE("step_in_init") { a->setup(c, 0, 0.0, 0.0, 0, 0.0); a->enter(c);
                           return a->do_step(c, 0.0, 1e-3, 1); }
    CASE("terminate_before_init") return a->terminate(c);
    CASE("step_past_stop_time") {         /* stopTime 2 ms: steps may end there, not after */
        a->setup(c, 0, 0.0, 0.0, 1, 2e-3);
        a->enter(c);
        a->exit_(c);
        int s1 = a->do_step(c, 0.0, 1e-3, 1), s2 = a->do_step(c, 1e-3, 1e-3, 1);
        printf("steps to the stop time: %d %d\n", s1, s2);
        return a->do_step(c, 2e-3, 1e-3, 1);
    }
    CASE("set_integer_of_real") { a->setup(c, 0, 0.0, 0.0, 0, 0.0); a->enter(c);
                                  return a->set_int(c, &in, 1, &i); }
    if (init(a, c)) return 98;
    CASE("get_unknown_vr") return a->get_real(c, &bad, 1, &x);
    CASE("set_unknown_vr") return a->set_real(c, &bad, 1, &x);
    CASE("get_integer_of_real") return a->get_int(c, &out, 1, &i);
    CASE("get_real_of_integer") return a->get_real(c, &ivr, 1, &x);
    CASE("set_output") return a->set_real(c, &out, 1, &x);
    CASE("set_parameter_after_init") return a->set_real(c, &par, 1, &x);
    CASE("set_integer_after_init") return a->set_int(c, &ivr, 1, &i);
    CASE("setup_after_init") return a->setup(c, 0, 0.0, 0.0, 0, 0.0);
    CASE("get_null_vr_array") return a->get_real(c, NULL, 2, xs);
    CASE("get_null_value_array") return a->get_real(c, vrs, 2, NULL);
    CASE("get_boolean") return a->get_bool(c, &in, 1, &i);
    CASE("step_nan_time") return a->do_step(c, NAN, 1e-3, 1);
    CASE("step_nan_size") return a->do_step(c, 0.0, NAN, 1);
    CASE("step_negative") return a->do_step(c, 0.0, -1e-3, 1);
    CASE("step_zero") return a->do_step(c, 0.0, 0.0, 1);
    CASE("step_inf") return a->do_step(c, 0.0, INFINITY, 1);
    CASE("step_backward") { a->do_step(c, 0.0, 1e-3, 1); a->do_step(c, 1e-3, 1e-3, 1);
                            return a->do_step(c, 0.0, 1e-3, 1); }
    CASE("set_null_state") return a->set_state(c, NULL);
    CASE("set_garbage_state") return a->set_state(c, (void *)junk);
    CASE("free_garbage_state") { st = (void *)junk; return a->free_state(c, &st); }
    CASE("deserialize_garbage") {
        char buf[24] = {16, 0, 0, 0, 0, 0, 0, 0, 'n', 'o', 't', ' ', 'a', ' ', 's', 't',
                        'a', 't', 'e', '!', 0, 0, 0, 0};
        return a->deserialize(c, buf, sizeof buf, &st);
    }
    CASE("deserialize_short") return a->deserialize(c, junk, 3, &st);
    CASE("serialize_small_buffer") {
        a->get_state(c, &st);
        return a->serialize(c, st, junk, 4);
    }
    CASE("state_from_other_instance") {
        fmi2Component d = make(a, dir, "m2", 1);
        init(a, d);
        a->get_state(d, &st);
        return a->set_state(c, st);
    }
    CASE("step_after_terminate") { a->do_step(c, 0.0, 1e-3, 1); a->terminate(c);
                                   return a->do_step(c, 1e-3, 1e-3, 1); }
    CASE("set_after_terminate") { a->terminate(c); return a->set_real(c, &in, 1, &x); }
    CASE("step_after_discard") {
        x = NAN;
        a->set_real(c, &in, 1, &x);
        int s = a->do_step(c, 0.0, 1e-3, 1);
        printf("first step with a NaN input: status %d\n", s);
        return a->do_step(c, 1e-3, 1e-3, 1);
    }
    CASE("cancel_step") return a->cancel(c);
    CASE("directional_derivative") return a->dir_deriv(c, &out, 1, &in, 1, &x, xs);
    CASE("status_unsupported_kind") return a->get_status(c, 3, &i);
    CASE("use_after_free") { a->free_(c); return a->do_step(c, 0.0, 1e-3, 1); }
    CASE("free_twice") { a->free_(c); a->free_(c); return -1; }
    printf("unknown case %s\n", which);
    return 97;
}

static double now(void) {
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return ts.tv_sec + 1e-9 * ts.tv_nsec;
}

static int bench(char **argv) {
    Api a;
    load(&a, argv[2], argv[3]);
    fmi2ValueReference sv[128], gv[128];
    size_t ns = parse_vrs(argv[4], sv), ng = parse_vrs(argv[5], gv);
    long n = atol(argv[6]);
    fmi2Component c = make(&a, argv[2], "bench", 1);
    if (!c || init(&a, c)) return 1;
    double x[128] = {0};
    for (int rep = 0; rep < 3; rep++) {          /* the last of 3 repeats (warm) */
        double t0 = now();
        for (long i = 0; i < n; i++) a.set_real(c, sv, ns, x);
        double t1 = now();
        for (long i = 0; i < n; i++) a.get_real(c, gv, ng, x);
        double t2 = now();
        if (rep == 2) {
            printf("set %zu values: %.1f ns/call\n", ns, (t1 - t0) / n * 1e9);
            printf("get %zu values: %.1f ns/call\n", ng, (t2 - t1) / n * 1e9);
        }
    }
    a.free_(c);
    return 0;
}

static int save(char **argv) {
    Api a;
    load(&a, argv[2], argv[3]);
    int steps = atoi(argv[4]);
    fmi2Component c = make(&a, argv[2], "save", 1);
    if (!c || init(&a, c)) return 1;
    for (int m = 0; m < steps; m++)
        if (a.do_step(c, m * 1e-3, 1e-3, 1)) { printf("step %d failed\n", m); return 1; }
    void *st = NULL;
    size_t n = 0;
    if (a.get_state(c, &st) || a.state_size(c, st, &n)) return 1;
    char *buf = malloc(n);
    if (!buf || a.serialize(c, st, buf, n)) return 1;
    FILE *f = fopen(argv[5], "wb");
    if (!f || fwrite(buf, 1, n, f) != n) return 1;
    fclose(f);
    printf("saved %zu bytes\n", n);
    a.free_state(c, &st);
    a.free_(c);
    free(buf);
    return 0;
}

static int restore(char **argv) {
    Api a;
    load(&a, argv[2], argv[3]);
    FILE *f = fopen(argv[4], "rb");
    if (!f) { printf("cannot read %s\n", argv[4]); return 1; }
    static char buf[1 << 22];
    size_t n = fread(buf, 1, sizeof buf, f);
    fclose(f);
    fmi2Component c = make(&a, argv[2], "restore", 1);
    if (!c || init(&a, c)) return 1;
    void *st = NULL;
    int s = a.deserialize(c, buf, n, &st);
    printf("deserialize %zu bytes: status %d\n", n, s);
    if (s == 0) printf("set state: status %d\n", a.set_state(c, st));
    printf("then doStep: status %d\n", a.do_step(c, 0.0, 1e-3, 1));
    a.terminate(c);
    a.free_(c);
    printf("host alive, %d messages\n", logged);
    return 0;
}

static int mixed(char **argv) {
    Api a;
    load(&a, argv[2], argv[3]);
    fmi2Component c = make_with(&a, argv[2], argv[4], "mixed", 1);
    printf("mixed: %s\n", c ? "instantiated" : "NULL");
    if (c) a.free_(c);
    return 0;
}

int main(int argc, char **argv) {
    if (argc >= 6 && !strcmp(argv[1], "save")) return save(argv);
    if (argc >= 5 && !strcmp(argv[1], "restore")) return restore(argv);
    if (argc >= 5 && !strcmp(argv[1], "mixed")) return mixed(argv);
    if (argc >= 7 && !strcmp(argv[1], "bench")) return bench(argv);
    if (argc >= 14 && !strcmp(argv[1], "loop")) return loop(argv);
    if (argc >= 9 && !strcmp(argv[1], "misuse")) {
        Api a;
        load(&a, argv[3], argv[4]);
        int s = misuse(&a, argv[3], argv[2], (fmi2ValueReference)atoi(argv[5]),
                       (fmi2ValueReference)atoi(argv[6]), (fmi2ValueReference)atoi(argv[7]),
                       (fmi2ValueReference)atoi(argv[8]));
        printf("case %s: status %d, %d messages\n", argv[2], s, logged);
        return 0;
    }
    fprintf(stderr, "usage: see the comment at the top of host.c\n");
    return 2;
}
