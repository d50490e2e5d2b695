/* uvms_fmi2.c: the native FMI 2.0 co-simulation layer of uvms-cosim's FMUs.
 *
 * One shared library, copied into every FMU as binaries/linux64/<modelIdentifier>.so. It
 * exports the whole FMI 2.0 co-simulation API and runs the FMU's pythonfmu slave (our
 * uvms_fmi.slave.ComponentSlave subclass) through a small Python adapter bundled in the
 * FMU (uvms_fmi/native.py). What it does that pythonfmu's prebuilt layer does not:
 *
 *  - No Python symbol is resolved at dlopen: every Python C API function is looked up
 *    with dlsym, in the process when an interpreter is already running there (fmpy,
 *    libcosimpy, Jupyter), else in the libpython named by the FMU's manifest
 *    (resources/uvms_runtime.txt, written at build) or found from UVMS_FMU_PYTHON (the
 *    Python executable to use on another machine), loaded with RTLD_GLOBAL so numpy's
 *    extension modules resolve against it. Only the types and structs of Python.h are
 *    used at compile time (a test checks the binary has no undefined Py symbol).
 *  - No teardown at exit: no destructors, no static objects; the interpreter it started
 *    is never finalised (the process ends it). Instances are freed by fmi2FreeInstance.
 *  - Every refusal is logged with status error or discard, whatever loggingOn says; a
 *    failed instantiation returns NULL with its reason logged.
 *  - FMI 2.0 as written: the GUID given to fmi2Instantiate must be the FMU's own (the
 *    manifest's, from modelDescription.xml), and a stop time defined in
 *    fmi2SetupExperiment is enforced (a step past it is fmi2Error).
 *  - FMU states are numbers only: serialised states are the adapter's versioned binary
 *    format (uvms_fmi/state.py: magic, version, CRC-32, kind, preset, build digest, array
 *    sizes), checked before a number is read; no byte is ever run as code.
 *  - Wrong calls never crash: instances and FMU states are checked against registries
 *    before they are dereferenced; calls in the wrong state, unknown value references,
 *    wrong types, bad times and out-of-range integers return fmi2Error (or fmi2Discard)
 *    with a message.
 *  - Cheap per-step calls: in step mode fmi2SetReal/fmi2GetReal copy between the host's
 *    arrays and the slave's signal block (a numpy array whose address the adapter hands
 *    over) in C, without Python; fmi2DoStep makes one Python call (vectorcall of the
 *    slave's bound do_step) only when the slave has no compiled step. Messages are
 *    fetched only when the slave's message counter (also shared memory) is non-zero.
 *  - No Python on the per-step path: after initialisation (and after fmi2SetFMUstate or
 *    fmi2Reset) the adapter hands over the component's compiled step (uvms.steps: a C
 *    function int32_t step(int64_t *args, double t, double h) and its argument table),
 *    and fmi2DoStep calls it directly, without the GIL. Only when it returns non-zero
 *    (it did nothing: a first step, a refill, or a refusal) does fmi2DoStep call the
 *    slave's Python do_step, which does the rare work or logs why it refuses.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>

#include <dlfcn.h>
#include <limits.h>
#include <math.h>
#include <pthread.h>
#include <stdarg.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>

#include "fmi2_types.h"

#define EXPORT __attribute__((visibility("default")))
#define MANIFEST "uvms_runtime.txt"
#define ENV_PYTHON "UVMS_FMU_PYTHON"
#define MSG_MAX 2048

/* ---- the Python C API, looked up at run time ------------------------------------------ */
static struct {
    int (*IsInitialized)(void);
    const char *(*GetVersion)(void);
    void (*ConfigInitPython)(PyConfig *);
    PyStatus (*ConfigSetBytesString)(PyConfig *, wchar_t **, const char *);
    void (*ConfigClear)(PyConfig *);
    PyStatus (*InitializeFromConfig)(const PyConfig *);
    int (*StatusException)(PyStatus);
    PyThreadState *(*SaveThread)(void);
    PyGILState_STATE (*GILEnsure)(void);
    void (*GILRelease)(PyGILState_STATE);
    PyObject *(*ImportModule)(const char *);
    PyObject *(*GetAttrString)(PyObject *, const char *);
    PyObject *(*CallObject)(PyObject *, PyObject *);
    PyObject *(*Vectorcall)(PyObject *, PyObject *const *, size_t, PyObject *);
    PyObject *(*FloatFromDouble)(double);
    double (*FloatAsDouble)(PyObject *);
    PyObject *(*LongFromLong)(long);
    PyObject *(*LongFromUnsignedLong)(unsigned long);
    long long (*LongAsLongLong)(PyObject *);
    PyObject *(*UnicodeFromString)(const char *);
    const char *(*UnicodeAsUTF8)(PyObject *);
    PyObject *(*BytesFromStringAndSize)(const char *, Py_ssize_t);
    int (*BytesAsStringAndSize)(PyObject *, char **, Py_ssize_t *);
    PyObject *(*TupleNew)(Py_ssize_t);
    int (*TupleSetItem)(PyObject *, Py_ssize_t, PyObject *);
    PyObject *(*SequenceGetItem)(PyObject *, Py_ssize_t);
    Py_ssize_t (*SequenceSize)(PyObject *);
    int (*SequenceContains)(PyObject *, PyObject *);
    int (*IsTrue)(PyObject *);
    PyObject *(*ErrOccurred)(void);
    void (*ErrFetch)(PyObject **, PyObject **, PyObject **);
    void (*ErrClear)(void);
    PyObject *(*Str)(PyObject *);
    void (*IncRef)(PyObject *);
    void (*DecRef)(PyObject *);
    PyObject *none;
} P;

static pthread_mutex_t python_lock = PTHREAD_MUTEX_INITIALIZER;
static int python_ready = 0;

/* ---- instances ------------------------------------------------------------------------ */
typedef enum { ST_INSTANTIATED, ST_INIT, ST_STEP, ST_STEP_FAILED, ST_TERMINATED, ST_ERROR }
    State;
static const char *STATE_NAMES[] = {"instantiated", "initialisation mode", "step mode",
                                    "after a discarded step", "terminated", "error"};

typedef struct FmuState {
    struct FmuState *next;
    uint64_t magic;
    PyObject *state;          /* the slave's snapshot (opaque Python object) */
    PyObject *bytes;          /* its serialised bytes, kept from fmi2SerializedFMUstateSize
                                 to fmi2SerializeFMUstate (encoded once), or NULL */
} FmuState;

#define STATE_MAGIC 0x75766d7353746174ULL    /* "uvmsStat" */

typedef struct Instance {
    struct Instance *next;
    char *name;
    fmi2CallbackLogger logger;
    fmi2ComponentEnvironment env;
    int logging_on;
    State state;
    double t_end;            /* end of the last step, for the backward-time check */
    int have_t;
    int stop_defined;        /* fmi2SetupExperiment's stopTimeDefined and stopTime */
    double stop_time;
    double last_ok_time;
    /* the adapter's bridge and its bound methods */
    PyObject *bridge, *do_step, *get_real, *set_real, *get_integer, *set_integer, *setup,
        *enter_init, *exit_init, *terminate, *reset, *get_state, *set_state, *serialize,
        *deserialize, *pop_messages;
    double *block;           /* inputs, then outputs: the slave's signal block */
    size_t n_block, n_inputs, n_vars;
    char *kinds;             /* per value reference: 'i' input, 'o' output, 'r' real
                                parameter, 'n' integer parameter */
    volatile int32_t *pending;   /* messages waiting in the slave */
    int32_t (*kernel)(int64_t *, double, double);   /* the compiled step, or NULL */
    int64_t *kernel_args;
    FmuState *states;
} Instance;

static Instance *instances = NULL;
static pthread_mutex_t registry_lock = PTHREAD_MUTEX_INITIALIZER;
/* the last logger handed to fmi2Instantiate: where messages about a NULL or unknown
 * instance go (there is no instance to take the logger from) */
static fmi2CallbackLogger last_logger = NULL;
static fmi2ComponentEnvironment last_env = NULL;

static void say(Instance *c, fmi2Status status, const char *category, const char *fmt, ...)
    __attribute__((format(printf, 4, 5)));

static void say(Instance *c, fmi2Status status, const char *category, const char *fmt, ...) {
    fmi2CallbackLogger logger = c ? c->logger : last_logger;
    if (!logger) return;
    /* refusals always reach the logger; ok/warning messages only with loggingOn */
    if (c && !c->logging_on && status < fmi2Discard) return;
    char buf[MSG_MAX];
    va_list ap;
    va_start(ap, fmt);
    vsnprintf(buf, sizeof buf, fmt, ap);
    va_end(ap);
    logger(c ? c->env : last_env, c ? c->name : "(none)", status, category, "%s",
           buf);
}

static const char *category_of(fmi2Status s) {
    switch (s) {
    case fmi2OK: return "logAll";
    case fmi2Warning: return "logStatusWarning";
    case fmi2Discard: return "logStatusDiscard";
    case fmi2Error: return "logStatusError";
    default: return "logStatusFatal";
    }
}

static int live(Instance *c) {
    int found = 0;
    pthread_mutex_lock(&registry_lock);
    for (Instance *p = instances; p; p = p->next)
        if (p == c) { found = 1; break; }
    pthread_mutex_unlock(&registry_lock);
    return found;
}

/* Check an instance handle before anything dereferences it. */
#define CHECK_INSTANCE(c, fn)                                                               \
    do {                                                                                    \
        if ((c) == NULL) {                                                                  \
            say(NULL, fmi2Error, "logStatusError", "%s: the instance is NULL", fn);          \
            return fmi2Error;                                                               \
        }                                                                                   \
        if (!live(c)) {                                                                     \
            say(NULL, fmi2Error, "logStatusError",                                          \
                "%s: %p is not a live instance of this FMU (freed already, or never "        \
                "instantiated)", fn, (void *)(c));                                          \
            return fmi2Error;                                                               \
        }                                                                                   \
    } while (0)

static fmi2Status wrong_state(Instance *c, const char *fn, const char *allowed) {
    say(c, fmi2Error, "logStatusError", "%s is not allowed %s%s (allowed %s)", fn,
        c->state == ST_INSTANTIATED || c->state == ST_TERMINATED || c->state == ST_ERROR ||
        c->state == ST_STEP_FAILED ? "" : "in ",
        c->state == ST_INSTANTIATED ? "before initialisation" :
        c->state == ST_TERMINATED ? "after fmi2Terminate" :
        c->state == ST_ERROR ? "after an error (only fmi2Reset, fmi2SetFMUstate, "
                               "fmi2FreeInstance and the getters are)" :
        STATE_NAMES[c->state], allowed);
    if (c->state != ST_TERMINATED && c->state != ST_ERROR) c->state = ST_ERROR;
    return fmi2Error;
}

/* ---- talking to Python ----------------------------------------------------------------- */
/* The text of the pending Python exception (cleared); "" if none. */
static void exception_text(char *buf, size_t size) {
    buf[0] = 0;
    if (!P.ErrOccurred()) return;
    PyObject *type, *value, *tb;
    P.ErrFetch(&type, &value, &tb);
    PyObject *s = value ? P.Str(value) : (type ? P.Str(type) : NULL);
    const char *text = s ? P.UnicodeAsUTF8(s) : NULL;
    const char *tname = type ? ((PyTypeObject *)type)->tp_name : "exception";
    snprintf(buf, size, "%s: %s", tname, text ? text : "(no message)");
    if (s) P.DecRef(s);
    if (type) P.DecRef(type);
    if (value) P.DecRef(value);
    if (tb) P.DecRef(tb);
    P.ErrClear();
}

/* Forward the slave's queued messages to the logger (the GIL is held). */
static void flush_messages(Instance *c) {
    if (!c->pending || *c->pending == 0) return;
    PyObject *msgs = P.CallObject(c->pop_messages, NULL);
    if (!msgs) {
        char err[MSG_MAX];
        exception_text(err, sizeof err);
        say(c, fmi2Error, "logStatusError", "cannot read the slave's messages: %s", err);
        return;
    }
    Py_ssize_t n = P.SequenceSize(msgs);
    for (Py_ssize_t i = 0; i < n; i++) {
        PyObject *m = P.SequenceGetItem(msgs, i);          /* (status, category, text) */
        if (!m) { P.ErrClear(); continue; }
        PyObject *st = P.SequenceGetItem(m, 0), *cat = P.SequenceGetItem(m, 1),
                 *txt = P.SequenceGetItem(m, 2);
        if (st && cat && txt) {
            long long s = P.LongAsLongLong(st);
            const char *cs = P.UnicodeAsUTF8(cat), *ts = P.UnicodeAsUTF8(txt);
            if (s < fmi2OK || s > fmi2Fatal) s = fmi2Error;
            say(c, (fmi2Status)s, cs ? cs : category_of((fmi2Status)s), "%s",
                ts ? ts : "(unreadable message)");
        }
        P.ErrClear();
        if (st) P.DecRef(st);
        if (cat) P.DecRef(cat);
        if (txt) P.DecRef(txt);
        P.DecRef(m);
    }
    P.DecRef(msgs);
}

/* Call a bridge method with a tuple of arguments (stolen); returns a new reference or NULL
 * with the exception logged as "<fn>: <text>". The GIL is held. */
static PyObject *call(Instance *c, const char *fn, PyObject *method, PyObject *args) {
    PyObject *r = P.CallObject(method, args);
    if (args) P.DecRef(args);
    if (!r) {
        char err[MSG_MAX];
        exception_text(err, sizeof err);
        flush_messages(c);
        say(c, fmi2Error, "logStatusError", "%s failed in the slave: %s", fn, err);
        return NULL;
    }
    flush_messages(c);
    return r;
}

/* A bridge call that returns True/False: OK, or `refused` (the slave logged why). */
static fmi2Status call_ok(Instance *c, const char *fn, PyObject *method, PyObject *args,
                          fmi2Status refused) {
    PyObject *r = call(c, fn, method, args);
    if (!r) return fmi2Error;
    int ok = P.IsTrue(r);
    P.DecRef(r);
    return ok > 0 ? fmi2OK : refused;
}

static PyObject *tuple_of(int n, ...) {
    PyObject *t = P.TupleNew(n);
    va_list ap;
    va_start(ap, n);
    for (int i = 0; i < n; i++) P.TupleSetItem(t, i, va_arg(ap, PyObject *));
    va_end(ap);
    return t;
}

/* ---- finding and starting Python ------------------------------------------------------- */
typedef struct {
    char python_version[32], executable[PATH_MAX], libpython[PATH_MAX], adapter[256],
        module[256], cls[256], guid[128];
} Manifest;

static int read_manifest(const char *resources, Manifest *m, char *err, size_t esize) {
    char path[PATH_MAX];
    snprintf(path, sizeof path, "%s/%s", resources, MANIFEST);
    FILE *f = fopen(path, "r");
    memset(m, 0, sizeof *m);
    if (!f) {
        snprintf(err, esize, "cannot read %s: this FMU was not built for the uvms-cosim "
                             "runtime (rebuild it with `uvms-cosim build`)", path);
        return 0;
    }
    char line[PATH_MAX + 64];
    while (fgets(line, sizeof line, f)) {
        line[strcspn(line, "\r\n")] = 0;
        char *eq = strchr(line, '=');
        if (!eq || line[0] == '#') continue;
        *eq = 0;
        const char *k = line, *v = eq + 1;
        struct { const char *key; char *dst; size_t n; } fields[] = {
            {"python_version", m->python_version, sizeof m->python_version},
            {"executable", m->executable, sizeof m->executable},
            {"libpython", m->libpython, sizeof m->libpython},
            {"adapter", m->adapter, sizeof m->adapter},
            {"module", m->module, sizeof m->module},
            {"class", m->cls, sizeof m->cls},
            {"guid", m->guid, sizeof m->guid}};
        for (size_t i = 0; i < sizeof fields / sizeof fields[0]; i++)
            if (!strcmp(k, fields[i].key)) snprintf(fields[i].dst, fields[i].n, "%s", v);
    }
    fclose(f);
    if (!m->adapter[0] || !m->module[0] || !m->cls[0] || !m->python_version[0] ||
        !m->guid[0]) {
        snprintf(err, esize, "%s lacks python_version, adapter, module, class or guid: "
                             "rebuild the FMU with `uvms-cosim build`", path);
        return 0;
    }
    return 1;
}

/* The libpython beside a Python executable: a venv's home (pyvenv.cfg), else the
 * executable's prefix; <base>/lib/libpython<ver>.so.1.0 or .so. */
static int libpython_of(const char *exe, const char *ver, char *out, size_t size) {
    char real[PATH_MAX], dir[PATH_MAX], cfg[PATH_MAX + 16], base[PATH_MAX];
    snprintf(dir, sizeof dir, "%s", exe);
    char *slash = strrchr(dir, '/');
    if (!slash) return 0;
    *slash = 0;                                   /* <prefix>/bin */
    base[0] = 0;
    snprintf(cfg, sizeof cfg, "%s/../pyvenv.cfg", dir);
    FILE *f = fopen(cfg, "r");
    if (f) {
        char line[PATH_MAX + 16];
        while (fgets(line, sizeof line, f)) {
            line[strcspn(line, "\r\n")] = 0;
            if (!strncmp(line, "home", 4)) {
                char *v = strchr(line, '=');
                if (v) {
                    v++;
                    while (*v == ' ') v++;
                    snprintf(base, sizeof base, "%s/..", v);   /* home is <base>/bin */
                }
            }
        }
        fclose(f);
    }
    if (!base[0]) {
        if (!realpath(exe, real)) return 0;
        char *s = strrchr(real, '/');
        if (!s) return 0;
        *s = 0;
        snprintf(base, sizeof base, "%s/..", real);
    }
    /* <base>/lib, then Debian's multiarch folder (a distribution's /usr/bin/python3) */
#if defined(__x86_64__)
    const char *dirs[] = {"lib", "lib/x86_64-linux-gnu"};
#elif defined(__aarch64__)
    const char *dirs[] = {"lib", "lib/aarch64-linux-gnu"};
#else
    const char *dirs[] = {"lib", "lib"};
#endif
    const char *suffixes[] = {".so.1.0", ".so"};
    for (int d = 0; d < 2; d++)
        for (int i = 0; i < 2; i++) {
            snprintf(out, size, "%s/%s/libpython%s%s", base, dirs[d], ver, suffixes[i]);
            if (access(out, R_OK) == 0) return 1;
        }
    return 0;
}

#define LOOK(field, name)                                                                   \
    do {                                                                                    \
        *(void **)&P.field = dlsym(h, name);                                                \
        if (!P.field) { snprintf(err, esize, "libpython has no %s", name); return 0; }       \
    } while (0)

static int resolve(void *h, char *err, size_t esize) {
    LOOK(IsInitialized, "Py_IsInitialized");
    LOOK(GetVersion, "Py_GetVersion");
    LOOK(ConfigInitPython, "PyConfig_InitPythonConfig");
    LOOK(ConfigSetBytesString, "PyConfig_SetBytesString");
    LOOK(ConfigClear, "PyConfig_Clear");
    LOOK(InitializeFromConfig, "Py_InitializeFromConfig");
    LOOK(StatusException, "PyStatus_Exception");
    LOOK(SaveThread, "PyEval_SaveThread");
    LOOK(GILEnsure, "PyGILState_Ensure");
    LOOK(GILRelease, "PyGILState_Release");
    LOOK(ImportModule, "PyImport_ImportModule");
    LOOK(GetAttrString, "PyObject_GetAttrString");
    LOOK(CallObject, "PyObject_CallObject");
    LOOK(Vectorcall, "PyObject_Vectorcall");
    LOOK(FloatFromDouble, "PyFloat_FromDouble");
    LOOK(FloatAsDouble, "PyFloat_AsDouble");
    LOOK(LongFromLong, "PyLong_FromLong");
    LOOK(LongFromUnsignedLong, "PyLong_FromUnsignedLong");
    LOOK(LongAsLongLong, "PyLong_AsLongLong");
    LOOK(UnicodeFromString, "PyUnicode_FromString");
    LOOK(UnicodeAsUTF8, "PyUnicode_AsUTF8");
    LOOK(BytesFromStringAndSize, "PyBytes_FromStringAndSize");
    LOOK(BytesAsStringAndSize, "PyBytes_AsStringAndSize");
    LOOK(TupleNew, "PyTuple_New");
    LOOK(TupleSetItem, "PyTuple_SetItem");
    LOOK(SequenceGetItem, "PySequence_GetItem");
    LOOK(SequenceSize, "PySequence_Size");
    LOOK(SequenceContains, "PySequence_Contains");
    LOOK(IsTrue, "PyObject_IsTrue");
    LOOK(ErrOccurred, "PyErr_Occurred");
    LOOK(ErrFetch, "PyErr_Fetch");
    LOOK(ErrClear, "PyErr_Clear");
    LOOK(Str, "PyObject_Str");
    LOOK(IncRef, "Py_IncRef");
    LOOK(DecRef, "Py_DecRef");
    P.none = (PyObject *)dlsym(h, "_Py_NoneStruct");
    if (!P.none) { snprintf(err, esize, "libpython has no _Py_NoneStruct"); return 0; }
    return 1;
}

static int version_matches(const char *want, char *err, size_t esize, const char *where) {
    const char *have = P.GetVersion();
    size_t n = strlen(want);
    if (strncmp(have, want, n) != 0 || (have[n] != '.' && have[n] != ' ' && have[n] != '+')) {
        snprintf(err, esize, "%s is Python %.20s, but this FMU was built for Python %s (its "
                 "compiled code and bundled packages are for that version): point %s at a "
                 "Python %s executable", where, have, want, ENV_PYTHON, want);
        return 0;
    }
    return 1;
}

/* Make sure an interpreter runs in this process; returns 1, or 0 with `err` filled. */
static int ensure_python(const Manifest *m, char *err, size_t esize) {
    pthread_mutex_lock(&python_lock);
    if (python_ready) {
        pthread_mutex_unlock(&python_lock);
        return 1;
    }
    int ok = 0;
    void *self = dlopen(NULL, RTLD_NOW);
    int (*running)(void) = self ? (int (*)(void))dlsym(self, "Py_IsInitialized") : NULL;
    if (running && running()) {
        /* a Python host (fmpy, libcosimpy, Jupyter): use its interpreter */
        ok = resolve(self, err, esize) &&
             version_matches(m->python_version, err, esize, "the host process's Python");
        goto done;
    }
    char lib[PATH_MAX], exe[PATH_MAX];
    const char *env = getenv(ENV_PYTHON);
    if (env && env[0]) {
        snprintf(exe, sizeof exe, "%s", env);
        if (access(exe, X_OK) != 0) {
            snprintf(err, esize, "%s = %s: not an executable file (it must name the Python "
                     "executable to run this FMU with, e.g. a venv's bin/python)",
                     ENV_PYTHON, env);
            goto done;
        }
        if (!libpython_of(exe, m->python_version, lib, sizeof lib)) {
            snprintf(err, esize, "%s = %s: no libpython%s.so found beside it (that Python "
                     "must be built with --enable-shared, version %s)", ENV_PYTHON, env,
                     m->python_version, m->python_version);
            goto done;
        }
    } else {
        snprintf(exe, sizeof exe, "%s", m->executable);
        snprintf(lib, sizeof lib, "%s", m->libpython);
        if (access(lib, R_OK) != 0) {
            snprintf(err, esize, "the Python this FMU was built with (%s, %s) is not on "
                     "this machine: set %s to a Python %s executable that has the packages "
                     "of the FMU's resources/requirements.txt", exe, lib, ENV_PYTHON,
                     m->python_version);
            goto done;
        }
    }
    void *h = dlopen(lib, RTLD_NOW | RTLD_GLOBAL);
    if (!h) {
        snprintf(err, esize, "cannot load %s: %s", lib, dlerror());
        goto done;
    }
    if (!resolve(h, err, esize) || !version_matches(m->python_version, err, esize, lib))
        goto done;
    if (!P.IsInitialized()) {
        PyConfig cfg;
        P.ConfigInitPython(&cfg);
        cfg.install_signal_handlers = 0;          /* the host's signals stay the host's */
        cfg.parse_argv = 0;
        PyStatus st = P.ConfigSetBytesString(&cfg, &cfg.program_name, exe);
        if (!P.StatusException(st)) st = P.ConfigSetBytesString(&cfg, &cfg.executable, exe);
        if (!P.StatusException(st)) st = P.InitializeFromConfig(&cfg);
        P.ConfigClear(&cfg);
        if (P.StatusException(st)) {
            snprintf(err, esize, "cannot start Python from %s (%s): %s", lib, exe,
                     st.err_msg ? st.err_msg : "unknown error");
            goto done;
        }
        P.SaveThread();                           /* release the GIL: calls take it */
    }
    ok = 1;
done:
    if (ok) python_ready = 1;
    pthread_mutex_unlock(&python_lock);
    return ok;
}

/* "file:///a/b%20c" -> "/a/b c" */
static int uri_to_path(const char *uri, char *out, size_t size) {
    if (!uri) return 0;
    const char *p = uri;
    if (!strncmp(p, "file://", 7)) {
        p += 7;
        if (*p != '/') {                          /* file://host/path: only localhost */
            if (!strncmp(p, "localhost/", 10)) p += 9;
            else return 0;
        }
    } else if (!strncmp(p, "file:", 5)) {
        p += 5;
    } else if (*p != '/') {
        return 0;                                 /* another scheme, or a relative path */
    }
    size_t n = 0;
    while (*p && n + 1 < size) {
        if (p[0] == '%' && p[1] && p[2]) {
            char hex[3] = {p[1], p[2], 0};
            out[n++] = (char)strtol(hex, NULL, 16);
            p += 3;
        } else {
            out[n++] = *p++;
        }
    }
    out[n] = 0;
    while (n > 1 && out[n - 1] == '/') out[--n] = 0;
    return n > 0;
}

static void release_python(Instance *c) {
    PyObject **fields[] = {&c->bridge, &c->do_step, &c->get_real, &c->set_real,
                           &c->get_integer, &c->set_integer, &c->setup, &c->enter_init,
                           &c->exit_init, &c->terminate, &c->reset, &c->get_state,
                           &c->set_state, &c->serialize, &c->deserialize, &c->pop_messages};
    for (size_t i = 0; i < sizeof fields / sizeof fields[0]; i++)
        if (*fields[i]) { P.DecRef(*fields[i]); *fields[i] = NULL; }
    for (FmuState *s = c->states, *n; s; s = n) {
        n = s->next;
        if (s->state) P.DecRef(s->state);
        if (s->bytes) P.DecRef(s->bytes);
        s->magic = 0;
        free(s);
    }
    c->states = NULL;
}

static void free_instance(Instance *c) {
    free(c->kinds);
    free(c->name);
    free(c);
}

static PyObject *attr(Instance *c, const char *name, char *err, size_t esize) {
    PyObject *a = P.GetAttrString(c->bridge, name);
    if (!a) {
        char e[512];
        exception_text(e, sizeof e);
        snprintf(err, esize, "the FMU's adapter has no %s (%s): rebuild the FMU", name, e);
    }
    return a;
}

static long long long_attr(Instance *c, const char *name, int *ok, char *err, size_t esize) {
    PyObject *a = attr(c, name, err, esize);
    if (!a) { *ok = 0; return 0; }
    long long v = P.LongAsLongLong(a);
    P.DecRef(a);
    if (P.ErrOccurred()) {
        exception_text(err, esize);
        *ok = 0;
    }
    return v;
}

/* The slave's compiled step as the adapter gives it now (GIL held): none before
 * initialisation, after a failure, or for a slave without one. */
static void read_kernel(Instance *c) {
    char err[256];
    int ok = 1;
    long long fn = long_attr(c, "kernel_address", &ok, err, sizeof err);
    long long args = ok ? long_attr(c, "kernel_args_address", &ok, err, sizeof err) : 0;
    P.ErrClear();
    c->kernel = ok && fn && args ? (int32_t (*)(int64_t *, double, double))(uintptr_t)fn
                                 : NULL;
    c->kernel_args = c->kernel ? (int64_t *)(uintptr_t)args : NULL;
}

/* Set up the Python side of a new instance (GIL held); 1 or 0 with err. */
static int connect(Instance *c, const Manifest *m, const char *resources, const char *guid,
                   int visible, char *err, size_t esize) {
    /* the resources folder first on sys.path (once: not again for every instance) */
    PyObject *sys = P.ImportModule("sys");
    PyObject *path = sys ? P.GetAttrString(sys, "path") : NULL;
    PyObject *where = P.UnicodeFromString(resources);
    int present = path && where ? P.SequenceContains(path, where) : -1;
    PyObject *r = NULL;
    if (present == 0) {
        PyObject *insert = P.GetAttrString(path, "insert");
        PyObject *args = insert ? tuple_of(2, P.LongFromLong(0), where) : NULL;
        where = NULL;                                   /* the tuple holds it now */
        r = args ? P.CallObject(insert, args) : NULL;
        if (args) P.DecRef(args);
        if (insert) P.DecRef(insert);
    } else if (present == 1) {
        r = P.none;
        P.IncRef(r);
    }
    if (where) P.DecRef(where);
    if (sys) P.DecRef(sys);
    if (path) P.DecRef(path);
    if (!r) { exception_text(err, esize); return 0; }
    P.DecRef(r);
    PyObject *adapter = P.ImportModule(m->adapter);
    if (!adapter) {
        char e[MSG_MAX - 256];
        exception_text(e, sizeof e);
        snprintf(err, esize, "cannot import the FMU's adapter %s from %s: %s", m->adapter,
                 resources, e);
        return 0;
    }
    PyObject *make = P.GetAttrString(adapter, "instantiate");
    P.DecRef(adapter);
    if (!make) { exception_text(err, esize); return 0; }
    PyObject *args = tuple_of(6, P.UnicodeFromString(m->module), P.UnicodeFromString(m->cls),
                              P.UnicodeFromString(c->name), P.UnicodeFromString(resources),
                              P.UnicodeFromString(guid ? guid : ""),
                              P.LongFromLong(visible ? 1 : 0));
    c->bridge = P.CallObject(make, args);
    P.DecRef(args);
    P.DecRef(make);
    if (!c->bridge) { exception_text(err, esize); return 0; }
    struct { PyObject **dst; const char *name; } methods[] = {
        {&c->do_step, "do_step"}, {&c->get_real, "get_real"}, {&c->set_real, "set_real"},
        {&c->get_integer, "get_integer"}, {&c->set_integer, "set_integer"},
        {&c->setup, "setup_experiment"}, {&c->enter_init, "enter_initialization_mode"},
        {&c->exit_init, "exit_initialization_mode"}, {&c->terminate, "terminate"},
        {&c->reset, "reset"}, {&c->get_state, "get_state"}, {&c->set_state, "set_state"},
        {&c->serialize, "serialize"}, {&c->deserialize, "deserialize"},
        {&c->pop_messages, "pop_messages"}};
    for (size_t i = 0; i < sizeof methods / sizeof methods[0]; i++)
        if (!(*methods[i].dst = attr(c, methods[i].name, err, esize))) return 0;
    int ok = 1;
    c->block = (double *)(uintptr_t)long_attr(c, "block_address", &ok, err, esize);
    c->n_block = (size_t)long_attr(c, "n_block", &ok, err, esize);
    c->n_inputs = (size_t)long_attr(c, "n_inputs", &ok, err, esize);
    c->n_vars = (size_t)long_attr(c, "n_vars", &ok, err, esize);
    c->pending = (volatile int32_t *)(uintptr_t)long_attr(c, "pending_address", &ok, err,
                                                          esize);
    if (!ok) return 0;
    PyObject *kinds = attr(c, "kinds", err, esize);
    if (!kinds) return 0;
    char *data;
    Py_ssize_t n;
    if (P.BytesAsStringAndSize(kinds, &data, &n) != 0 || (size_t)n != c->n_vars ||
        c->n_inputs > c->n_block || c->n_block > c->n_vars || !c->block) {
        P.ErrClear();
        P.DecRef(kinds);
        snprintf(err, esize, "the FMU's adapter gave an inconsistent variable table");
        return 0;
    }
    c->kinds = malloc((size_t)n + 1);
    if (!c->kinds) {
        P.DecRef(kinds);
        snprintf(err, esize, "out of memory");
        return 0;
    }
    memcpy(c->kinds, data, (size_t)n);
    P.DecRef(kinds);
    return 1;
}

/* ---- FMI 2.0: inquiry, instantiation ----------------------------------------------------- */
EXPORT const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }
EXPORT const char *fmi2GetVersion(void) { return fmi2Version; }

EXPORT fmi2Component fmi2Instantiate(fmi2String instanceName, fmi2Type fmuType,
                                     fmi2String fmuGUID, fmi2String fmuResourceLocation,
                                     const fmi2CallbackFunctions *functions,
                                     fmi2Boolean visible, fmi2Boolean loggingOn) {
    if (!functions || !functions->logger) return NULL;   /* nobody to tell: FMI requires it */
    last_logger = functions->logger;
    last_env = functions->componentEnvironment;
    Instance *c = calloc(1, sizeof *c);
    if (!c) return NULL;
    c->name = strdup(instanceName && instanceName[0] ? instanceName : "(unnamed)");
    if (!c->name) {
        free(c);
        return NULL;
    }
    c->logger = functions->logger;
    c->env = functions->componentEnvironment;
    c->logging_on = loggingOn ? 1 : 0;
    char err[MSG_MAX], resources[PATH_MAX];
    Manifest m;
    if (fmuType != fmi2CoSimulation) {
        say(c, fmi2Error, "logStatusError", "fmi2Instantiate: fmuType = %d (%s) is not "
            "supported: this FMU supports only co-simulation (fmuType = fmi2CoSimulation, "
            "%d)", (int)fmuType, fmuType == fmi2ModelExchange ? "fmi2ModelExchange"
            : "not an fmi2Type", (int)fmi2CoSimulation);
        goto fail;
    }
    if (!uri_to_path(fmuResourceLocation, resources, sizeof resources)) {
        say(c, fmi2Error, "logStatusError", "fmi2Instantiate: fmuResourceLocation %s is "
            "not a file: URI of the FMU's resources folder",
            fmuResourceLocation ? fmuResourceLocation : "(NULL)");
        goto fail;
    }
    if (!read_manifest(resources, &m, err, sizeof err)) {
        say(c, fmi2Error, "logStatusError", "fmi2Instantiate: %s", err);
        goto fail;
    }
    /* FMI 2.0: the GUID of the modelDescription.xml the host read must be the FMU's */
    if (!fmuGUID || strcmp(fmuGUID, m.guid) != 0) {
        say(c, fmi2Error, "logStatusError", "fmi2Instantiate: fmuGUID = \"%s\" is not the "
            "GUID of this FMU (%s, GUID \"%s\", from %s/%s): pass the guid of the FMU's own "
            "modelDescription.xml (a host that read another FMU's, or the files of two FMUs "
            "mixed up)", fmuGUID ? fmuGUID : "(NULL)", m.cls, m.guid, resources, MANIFEST);
        goto fail;
    }
    if (!ensure_python(&m, err, sizeof err)) {
        say(c, fmi2Error, "logStatusError", "fmi2Instantiate: %s", err);
        goto fail;
    }
    PyGILState_STATE g = P.GILEnsure();
    int ok = connect(c, &m, resources, fmuGUID, visible, err, sizeof err);
    if (ok) flush_messages(c);
    else release_python(c);
    P.GILRelease(g);
    if (!ok) {
        say(c, fmi2Error, "logStatusError", "fmi2Instantiate: %s", err);
        goto fail;
    }
    c->state = ST_INSTANTIATED;
    pthread_mutex_lock(&registry_lock);
    c->next = instances;
    instances = c;
    pthread_mutex_unlock(&registry_lock);
    return c;
fail:
    free_instance(c);
    return NULL;
}

EXPORT void fmi2FreeInstance(fmi2Component comp) {
    Instance *c = comp;
    if (!c) return;
    pthread_mutex_lock(&registry_lock);
    Instance **pp = &instances;
    while (*pp && *pp != c) pp = &(*pp)->next;
    int found = *pp != NULL;
    if (found) *pp = c->next;
    pthread_mutex_unlock(&registry_lock);
    if (!found) {
        say(NULL, fmi2Error, "logStatusError", "fmi2FreeInstance: %p is not a live "
            "instance of this FMU (freed already?); nothing done", comp);
        return;
    }
    /* the fallback logger: a live instance's, or this one's if its environment pointer is
     * NULL (nothing that can dangle once the instance is gone) */
    pthread_mutex_lock(&registry_lock);
    if (last_logger == c->logger && last_env == c->env && (instances || c->env)) {
        last_logger = instances ? instances->logger : NULL;
        last_env = instances ? instances->env : NULL;
    }
    pthread_mutex_unlock(&registry_lock);
    PyGILState_STATE g = P.GILEnsure();
    release_python(c);
    P.GILRelease(g);
    free_instance(c);
}

EXPORT fmi2Status fmi2SetDebugLogging(fmi2Component comp, fmi2Boolean loggingOn,
                                      size_t nCategories, const fmi2String categories[]) {
    Instance *c = comp;
    CHECK_INSTANCE(c, "fmi2SetDebugLogging");
    (void)nCategories;
    (void)categories;
    c->logging_on = loggingOn ? 1 : 0;
    return fmi2OK;
}

/* ---- the state machine -------------------------------------------------------------------- */
EXPORT fmi2Status fmi2SetupExperiment(fmi2Component comp, fmi2Boolean toleranceDefined,
                                      fmi2Real tolerance, fmi2Real startTime,
                                      fmi2Boolean stopTimeDefined, fmi2Real stopTime) {
    Instance *c = comp;
    CHECK_INSTANCE(c, "fmi2SetupExperiment");
    if (c->state != ST_INSTANTIATED)
        return wrong_state(c, "fmi2SetupExperiment", "once, after fmi2Instantiate");
    if (!isfinite(startTime) || (stopTimeDefined && !(stopTime >= startTime))) {
        say(c, fmi2Error, "logStatusError", "fmi2SetupExperiment: startTime = %g, stopTime "
            "= %g: the start time must be finite and the stop time (if defined) not before "
            "it", startTime, stopTimeDefined ? stopTime : NAN);
        return fmi2Error;
    }
    c->t_end = startTime;
    c->have_t = 1;
    c->last_ok_time = startTime;
    c->stop_defined = stopTimeDefined ? 1 : 0;
    c->stop_time = stopTime;
    PyGILState_STATE g = P.GILEnsure();
    fmi2Status s = call_ok(c, "fmi2SetupExperiment", c->setup,
                           tuple_of(3, P.FloatFromDouble(startTime),
                                    P.FloatFromDouble(stopTimeDefined ? stopTime : NAN),
                                    P.FloatFromDouble(toleranceDefined ? tolerance : NAN)),
                           fmi2Error);
    P.GILRelease(g);
    return s;
}

static fmi2Status simple(Instance *c, const char *fn, PyObject *method, State next,
                         fmi2Status refused) {
    PyGILState_STATE g = P.GILEnsure();
    fmi2Status s = call_ok(c, fn, method, NULL, refused);
    P.GILRelease(g);
    if (s == fmi2OK) c->state = next;
    else if (s == fmi2Error) c->state = ST_ERROR;
    return s;
}

EXPORT fmi2Status fmi2EnterInitializationMode(fmi2Component comp) {
    Instance *c = comp;
    CHECK_INSTANCE(c, "fmi2EnterInitializationMode");
    if (c->state != ST_INSTANTIATED)
        return wrong_state(c, "fmi2EnterInitializationMode", "once, after fmi2Instantiate");
    return simple(c, "fmi2EnterInitializationMode", c->enter_init, ST_INIT, fmi2Error);
}

EXPORT fmi2Status fmi2ExitInitializationMode(fmi2Component comp) {
    Instance *c = comp;
    CHECK_INSTANCE(c, "fmi2ExitInitializationMode");
    if (c->state != ST_INIT)
        return wrong_state(c, "fmi2ExitInitializationMode",
                           "only after fmi2EnterInitializationMode");
    /* a parameter the slave refuses here (out of range ...) is an error: the instance
     * cannot be used with it */
    fmi2Status s = simple(c, "fmi2ExitInitializationMode", c->exit_init, ST_STEP, fmi2Error);
    PyGILState_STATE g = P.GILEnsure();
    read_kernel(c);
    P.GILRelease(g);
    return s;
}

EXPORT fmi2Status fmi2Terminate(fmi2Component comp) {
    Instance *c = comp;
    CHECK_INSTANCE(c, "fmi2Terminate");
    if (c->state != ST_STEP && c->state != ST_STEP_FAILED)
        return wrong_state(c, "fmi2Terminate", "in step mode or after a discarded step");
    return simple(c, "fmi2Terminate", c->terminate, ST_TERMINATED, fmi2Error);
}

EXPORT fmi2Status fmi2Reset(fmi2Component comp) {
    Instance *c = comp;
    CHECK_INSTANCE(c, "fmi2Reset");
    fmi2Status s = simple(c, "fmi2Reset", c->reset, ST_INSTANTIATED, fmi2Error);
    if (s == fmi2OK) {                      /* a fresh slave: its block and do_step */
        c->have_t = 0;
        c->t_end = 0.0;
        c->stop_defined = 0;                /* fmi2SetupExperiment comes again */
        char err[MSG_MAX];
        int ok = 1;
        PyGILState_STATE g = P.GILEnsure();
        read_kernel(c);                     /* none until it is initialised again */
        c->block = (double *)(uintptr_t)long_attr(c, "block_address", &ok, err, sizeof err);
        PyObject *step = ok ? attr(c, "do_step", err, sizeof err) : NULL;
        if (step) {
            P.DecRef(c->do_step);
            c->do_step = step;
        }
        P.GILRelease(g);
        if (!ok || !step || !c->block) {
            say(c, fmi2Error, "logStatusError", "fmi2Reset: %s", err);
            c->state = ST_ERROR;
            return fmi2Error;
        }
    }
    return s;
}

/* ---- values --------------------------------------------------------------------------- */
static int check_refs(Instance *c, const char *fn, const fmi2ValueReference vr[], size_t nvr,
                      const void *values) {
    if (nvr == 0) return 1;
    if (!vr || !values) {
        say(c, fmi2Error, "logStatusError", "%s: %s is NULL with nvr = %zu", fn,
            !vr ? "the value reference array" : "the value array", nvr);
        return 0;
    }
    for (size_t i = 0; i < nvr; i++)
        if (vr[i] >= c->n_vars) {
            say(c, fmi2Error, "logStatusError", "%s: value reference %u (element %zu) is "
                "unknown: this FMU has value references 0 to %zu", fn, vr[i], i,
                c->n_vars - 1);
            return 0;
        }
    return 1;
}

static int check_kind(Instance *c, const char *fn, const fmi2ValueReference vr[], size_t nvr,
                      const char *allowed, const char *type) {
    for (size_t i = 0; i < nvr; i++)
        if (!strchr(allowed, c->kinds[vr[i]])) {
            char k = c->kinds[vr[i]];
            say(c, fmi2Error, "logStatusError", "%s: value reference %u is %s, not %s", fn,
                vr[i], k == 'n' ? "an Integer parameter" : k == 'o' ? "a Real output" :
                k == 'i' ? "a Real input" : "a Real parameter", type);
            return 0;
        }
    return 1;
}

/* A list of value references for the Python path. */
static PyObject *refs_list(const fmi2ValueReference vr[], size_t nvr) {
    PyObject *t = P.TupleNew((Py_ssize_t)nvr);
    for (size_t i = 0; i < nvr; i++)
        P.TupleSetItem(t, (Py_ssize_t)i, P.LongFromUnsignedLong(vr[i]));
    return t;
}

EXPORT fmi2Status fmi2GetReal(fmi2Component comp, const fmi2ValueReference vr[], size_t nvr,
                              fmi2Real value[]) {
    Instance *c = comp;
    CHECK_INSTANCE(c, "fmi2GetReal");
    if (c->state == ST_INSTANTIATED)
        return wrong_state(c, "fmi2GetReal", "from fmi2EnterInitializationMode on");
    if (!check_refs(c, "fmi2GetReal", vr, nvr, value)) return fmi2Error;
    int fast = c->state != ST_INIT;
    for (size_t i = 0; fast && i < nvr; i++) fast = vr[i] < c->n_block;
    if (fast) {                        /* the signal block, in C */
        const double *b = c->block;
        for (size_t i = 0; i < nvr; i++) value[i] = b[vr[i]];
        return fmi2OK;
    }
    if (!check_kind(c, "fmi2GetReal", vr, nvr, "ior", "a Real")) return fmi2Error;
    PyGILState_STATE g = P.GILEnsure();
    PyObject *r = call(c, "fmi2GetReal", c->get_real, tuple_of(1, refs_list(vr, nvr)));
    fmi2Status s = fmi2Error;
    if (r) {
        if (P.SequenceSize(r) == (Py_ssize_t)nvr) {
            s = fmi2OK;
            for (size_t i = 0; i < nvr; i++) {
                PyObject *x = P.SequenceGetItem(r, (Py_ssize_t)i);
                value[i] = x ? P.FloatAsDouble(x) : NAN;
                if (x) P.DecRef(x);
            }
        }
        if (P.ErrOccurred()) {
            s = fmi2Error;
            P.ErrClear();
        }
        P.DecRef(r);
    }
    P.GILRelease(g);
    return s;
}

EXPORT fmi2Status fmi2SetReal(fmi2Component comp, const fmi2ValueReference vr[], size_t nvr,
                              const fmi2Real value[]) {
    Instance *c = comp;
    CHECK_INSTANCE(c, "fmi2SetReal");
    if (c->state == ST_TERMINATED || c->state == ST_ERROR || c->state == ST_STEP_FAILED)
        return wrong_state(c, "fmi2SetReal", "before fmi2Terminate");
    if (!check_refs(c, "fmi2SetReal", vr, nvr, value)) return fmi2Error;
    int stepping = c->state == ST_STEP;
    if (!check_kind(c, "fmi2SetReal", vr, nvr, stepping ? "i" : "ir",
                    stepping ? "a Real input (parameters are fixed after initialisation; "
                               "outputs cannot be set)" : "a Real input or parameter"))
        return fmi2Error;
    if (stepping) {                    /* inputs, in C */
        double *b = c->block;
        for (size_t i = 0; i < nvr; i++) b[vr[i]] = value[i];
        return fmi2OK;
    }
    PyGILState_STATE g = P.GILEnsure();
    PyObject *vals = P.TupleNew((Py_ssize_t)nvr);
    for (size_t i = 0; i < nvr; i++)
        P.TupleSetItem(vals, (Py_ssize_t)i, P.FloatFromDouble(value[i]));
    fmi2Status s = call_ok(c, "fmi2SetReal", c->set_real,
                           tuple_of(2, refs_list(vr, nvr), vals), fmi2Error);
    P.GILRelease(g);
    return s;
}

EXPORT fmi2Status fmi2GetInteger(fmi2Component comp, const fmi2ValueReference vr[],
                                 size_t nvr, fmi2Integer value[]) {
    Instance *c = comp;
    CHECK_INSTANCE(c, "fmi2GetInteger");
    if (c->state == ST_INSTANTIATED)
        return wrong_state(c, "fmi2GetInteger", "from fmi2EnterInitializationMode on");
    if (!check_refs(c, "fmi2GetInteger", vr, nvr, value) ||
        !check_kind(c, "fmi2GetInteger", vr, nvr, "n", "an Integer"))
        return fmi2Error;
    if (nvr == 0) return fmi2OK;
    PyGILState_STATE g = P.GILEnsure();
    PyObject *r = call(c, "fmi2GetInteger", c->get_integer, tuple_of(1, refs_list(vr, nvr)));
    fmi2Status s = fmi2Error;
    if (r && P.SequenceSize(r) == (Py_ssize_t)nvr) {
        s = fmi2OK;
        for (size_t i = 0; i < nvr; i++) {
            PyObject *x = P.SequenceGetItem(r, (Py_ssize_t)i);
            long long v = x ? P.LongAsLongLong(x) : 0;
            if (x) P.DecRef(x);
            if (v < INT_MIN || v > INT_MAX) {
                say(c, fmi2Error, "logStatusError", "fmi2GetInteger: value reference %u "
                    "holds %lld, outside the range of fmi2Integer", vr[i], v);
                s = fmi2Error;
            }
            value[i] = (fmi2Integer)v;
        }
        if (P.ErrOccurred()) { P.ErrClear(); s = fmi2Error; }
    }
    if (r) P.DecRef(r);
    P.GILRelease(g);
    return s;
}

EXPORT fmi2Status fmi2SetInteger(fmi2Component comp, const fmi2ValueReference vr[],
                                 size_t nvr, const fmi2Integer value[]) {
    Instance *c = comp;
    CHECK_INSTANCE(c, "fmi2SetInteger");
    if (c->state != ST_INSTANTIATED && c->state != ST_INIT)
        return wrong_state(c, "fmi2SetInteger", "before fmi2ExitInitializationMode (the "
                                                "Integer parameters are fixed)");
    if (!check_refs(c, "fmi2SetInteger", vr, nvr, value) ||
        !check_kind(c, "fmi2SetInteger", vr, nvr, "n", "an Integer parameter"))
        return fmi2Error;
    if (nvr == 0) return fmi2OK;
    PyGILState_STATE g = P.GILEnsure();
    PyObject *vals = P.TupleNew((Py_ssize_t)nvr);
    for (size_t i = 0; i < nvr; i++)
        P.TupleSetItem(vals, (Py_ssize_t)i, P.LongFromLong(value[i]));
    fmi2Status s = call_ok(c, "fmi2SetInteger", c->set_integer,
                           tuple_of(2, refs_list(vr, nvr), vals), fmi2Error);
    P.GILRelease(g);
    return s;
}

static fmi2Status no_such(Instance *c, const char *fn, size_t nvr, const char *type) {
    if (nvr == 0) return fmi2OK;
    say(c, fmi2Error, "logStatusError", "%s: this FMU has no %s variables", fn, type);
    return fmi2Error;
}

EXPORT fmi2Status fmi2GetBoolean(fmi2Component comp, const fmi2ValueReference vr[],
                                 size_t nvr, fmi2Boolean value[]) {
    Instance *c = comp;
    CHECK_INSTANCE(c, "fmi2GetBoolean");
    (void)vr; (void)value;
    return no_such(c, "fmi2GetBoolean", nvr, "Boolean");
}

EXPORT fmi2Status fmi2SetBoolean(fmi2Component comp, const fmi2ValueReference vr[],
                                 size_t nvr, const fmi2Boolean value[]) {
    Instance *c = comp;
    CHECK_INSTANCE(c, "fmi2SetBoolean");
    (void)vr; (void)value;
    return no_such(c, "fmi2SetBoolean", nvr, "Boolean");
}

EXPORT fmi2Status fmi2GetString(fmi2Component comp, const fmi2ValueReference vr[],
                                size_t nvr, fmi2String value[]) {
    Instance *c = comp;
    CHECK_INSTANCE(c, "fmi2GetString");
    (void)vr; (void)value;
    return no_such(c, "fmi2GetString", nvr, "String");
}

EXPORT fmi2Status fmi2SetString(fmi2Component comp, const fmi2ValueReference vr[],
                                size_t nvr, const fmi2String value[]) {
    Instance *c = comp;
    CHECK_INSTANCE(c, "fmi2SetString");
    (void)vr; (void)value;
    return no_such(c, "fmi2SetString", nvr, "String");
}

/* ---- stepping --------------------------------------------------------------------------- */
EXPORT fmi2Status fmi2DoStep(fmi2Component comp, fmi2Real currentCommunicationPoint,
                             fmi2Real communicationStepSize,
                             fmi2Boolean noSetFMUStatePriorToCurrentPoint) {
    Instance *c = comp;
    (void)noSetFMUStatePriorToCurrentPoint;
    CHECK_INSTANCE(c, "fmi2DoStep");
    if (c->state != ST_STEP)
        return wrong_state(c, "fmi2DoStep", c->state == ST_STEP_FAILED ?
                           "again only after fmi2SetFMUstate or fmi2Reset" :
                           "after fmi2ExitInitializationMode");
    double t = currentCommunicationPoint, h = communicationStepSize;
    if (!isfinite(t) || !isfinite(h) || !(h > 0.0)) {
        say(c, fmi2Error, "logStatusError", "fmi2DoStep: currentCommunicationPoint = %.17g "
            "s, communicationStepSize = %.17g s: both must be finite and the step > 0", t, h);
        return fmi2Error;
    }
    if (c->have_t && t < c->t_end - 1e-9 * (1.0 + fabs(c->t_end))) {
        say(c, fmi2Error, "logStatusError", "fmi2DoStep: currentCommunicationPoint = %.17g "
            "s is before the end of the last step (%.17g s): time runs forward (restore an "
            "earlier state with fmi2SetFMUstate to go back)", t, c->t_end);
        return fmi2Error;
    }
    if (c->stop_defined && t + h > c->stop_time + 1e-9 * (1.0 + fabs(c->stop_time))) {
        say(c, fmi2Error, "logStatusError", "fmi2DoStep: the step from t = %.17g s over h = "
            "%.17g s ends at %.17g s, after stopTime = %.17g s defined by "
            "fmi2SetupExperiment: steps may end at the stop time, not after it (FMI 2.0)",
            t, h, t + h, c->stop_time);
        return fmi2Error;
    }
    if (c->kernel && c->kernel(c->kernel_args, t, h) == 0) {    /* compiled, no Python */
        c->t_end = t + h;
        c->have_t = 1;
        c->last_ok_time = t + h;
        return fmi2OK;
    }
    PyGILState_STATE g = P.GILEnsure();
    PyObject *args[2] = {P.FloatFromDouble(t), P.FloatFromDouble(h)};
    PyObject *r = P.Vectorcall(c->do_step, args, 2, NULL);
    P.DecRef(args[0]);
    P.DecRef(args[1]);
    fmi2Status s;
    if (!r) {
        char err[MSG_MAX];
        exception_text(err, sizeof err);
        flush_messages(c);
        say(c, fmi2Error, "logStatusError", "fmi2DoStep failed in the slave: %s", err);
        s = fmi2Error;
    } else {
        int ok = P.IsTrue(r);
        P.DecRef(r);
        flush_messages(c);
        s = ok > 0 ? fmi2OK : fmi2Discard;
    }
    P.GILRelease(g);
    if (s == fmi2OK) {
        c->t_end = t + h;
        c->have_t = 1;
        c->last_ok_time = t + h;
    } else {
        c->state = s == fmi2Discard ? ST_STEP_FAILED : ST_ERROR;
    }
    return s;
}

EXPORT fmi2Status fmi2CancelStep(fmi2Component comp) {
    Instance *c = comp;
    CHECK_INSTANCE(c, "fmi2CancelStep");
    say(c, fmi2Error, "logStatusError", "fmi2CancelStep: fmi2DoStep never returns "
        "fmi2Pending here, so there is no step to cancel");
    return fmi2Error;
}

EXPORT fmi2Status fmi2GetStatus(fmi2Component comp, const fmi2StatusKind s,
                                fmi2Status *value) {
    Instance *c = comp;
    CHECK_INSTANCE(c, "fmi2GetStatus");
    if (!value || s != fmi2DoStepStatus) {
        say(c, fmi2Discard, "logStatusDiscard", "fmi2GetStatus: only fmi2DoStepStatus is "
            "provided (and the value pointer must not be NULL)");
        return fmi2Discard;
    }
    *value = c->state == ST_STEP_FAILED ? fmi2Discard : c->state == ST_ERROR ? fmi2Error
                                                                            : fmi2OK;
    return fmi2OK;
}

EXPORT fmi2Status fmi2GetRealStatus(fmi2Component comp, const fmi2StatusKind s,
                                    fmi2Real *value) {
    Instance *c = comp;
    CHECK_INSTANCE(c, "fmi2GetRealStatus");
    if (!value || s != fmi2LastSuccessfulTime) {
        say(c, fmi2Discard, "logStatusDiscard", "fmi2GetRealStatus: only "
            "fmi2LastSuccessfulTime is provided (and the value pointer must not be NULL)");
        return fmi2Discard;
    }
    *value = c->last_ok_time;
    return fmi2OK;
}

EXPORT fmi2Status fmi2GetIntegerStatus(fmi2Component comp, const fmi2StatusKind s,
                                       fmi2Integer *value) {
    Instance *c = comp;
    CHECK_INSTANCE(c, "fmi2GetIntegerStatus");
    (void)s; (void)value;
    say(c, fmi2Discard, "logStatusDiscard", "fmi2GetIntegerStatus: no integer status");
    return fmi2Discard;
}

EXPORT fmi2Status fmi2GetBooleanStatus(fmi2Component comp, const fmi2StatusKind s,
                                       fmi2Boolean *value) {
    Instance *c = comp;
    CHECK_INSTANCE(c, "fmi2GetBooleanStatus");
    if (!value || s != fmi2Terminated) {
        say(c, fmi2Discard, "logStatusDiscard", "fmi2GetBooleanStatus: only fmi2Terminated "
            "is provided (and the value pointer must not be NULL)");
        return fmi2Discard;
    }
    /* a discarded step ends this FMU's simulation: the master should stop */
    *value = c->state == ST_STEP_FAILED ? fmi2True : fmi2False;
    return fmi2OK;
}

EXPORT fmi2Status fmi2GetStringStatus(fmi2Component comp, const fmi2StatusKind s,
                                      fmi2String *value) {
    Instance *c = comp;
    CHECK_INSTANCE(c, "fmi2GetStringStatus");
    (void)s; (void)value;
    say(c, fmi2Discard, "logStatusDiscard", "fmi2GetStringStatus: no string status");
    return fmi2Discard;
}

EXPORT fmi2Status fmi2SetRealInputDerivatives(fmi2Component comp,
                                              const fmi2ValueReference vr[], size_t nvr,
                                              const fmi2Integer order[],
                                              const fmi2Real value[]) {
    Instance *c = comp;
    CHECK_INSTANCE(c, "fmi2SetRealInputDerivatives");
    (void)vr; (void)nvr; (void)order; (void)value;
    say(c, fmi2Error, "logStatusError", "fmi2SetRealInputDerivatives: not supported "
        "(canInterpolateInputs is false)");
    return fmi2Error;
}

EXPORT fmi2Status fmi2GetRealOutputDerivatives(fmi2Component comp,
                                               const fmi2ValueReference vr[], size_t nvr,
                                               const fmi2Integer order[], fmi2Real value[]) {
    Instance *c = comp;
    CHECK_INSTANCE(c, "fmi2GetRealOutputDerivatives");
    (void)vr; (void)nvr; (void)order; (void)value;
    say(c, fmi2Error, "logStatusError", "fmi2GetRealOutputDerivatives: not supported "
        "(maxOutputDerivativeOrder is 0)");
    return fmi2Error;
}

EXPORT fmi2Status fmi2GetDirectionalDerivative(fmi2Component comp,
                                               const fmi2ValueReference vUnknown_ref[],
                                               size_t nUnknown,
                                               const fmi2ValueReference vKnown_ref[],
                                               size_t nKnown, const fmi2Real dvKnown[],
                                               fmi2Real dvUnknown[]) {
    Instance *c = comp;
    CHECK_INSTANCE(c, "fmi2GetDirectionalDerivative");
    (void)vUnknown_ref; (void)nUnknown; (void)vKnown_ref; (void)nKnown; (void)dvKnown;
    (void)dvUnknown;
    say(c, fmi2Error, "logStatusError", "fmi2GetDirectionalDerivative: not supported "
        "(providesDirectionalDerivative is false)");
    return fmi2Error;
}

/* ---- FMU state ---------------------------------------------------------------------------- */
static FmuState *find_state(Instance *c, fmi2FMUstate s) {
    for (FmuState *p = c->states; p; p = p->next)
        if ((void *)p == s && p->magic == STATE_MAGIC) return p;
    return NULL;
}

static FmuState *new_state(Instance *c, PyObject *obj) {
    FmuState *s = calloc(1, sizeof *s);
    if (!s) {
        P.DecRef(obj);
        say(c, fmi2Error, "logStatusError", "out of memory for an FMU state");
        return NULL;
    }
    s->magic = STATE_MAGIC;
    s->state = obj;
    s->next = c->states;
    c->states = s;
    return s;
}

EXPORT fmi2Status fmi2GetFMUstate(fmi2Component comp, fmi2FMUstate *FMUstate) {
    Instance *c = comp;
    CHECK_INSTANCE(c, "fmi2GetFMUstate");
    if (!FMUstate) {
        say(c, fmi2Error, "logStatusError", "fmi2GetFMUstate: the FMUstate pointer is NULL");
        return fmi2Error;
    }
    PyGILState_STATE g = P.GILEnsure();
    PyObject *obj = call(c, "fmi2GetFMUstate", c->get_state, NULL);
    if (obj) {
        FmuState *old = *FMUstate ? find_state(c, *FMUstate) : NULL;
        if (old) {                          /* "update the given state" (FMI 2.0) */
            P.DecRef(old->state);
            old->state = obj;
            if (old->bytes) { P.DecRef(old->bytes); old->bytes = NULL; }
        } else if (!(*FMUstate = new_state(c, obj))) {
            obj = NULL;
        }
    }
    P.GILRelease(g);
    return obj ? fmi2OK : fmi2Error;
}

EXPORT fmi2Status fmi2SetFMUstate(fmi2Component comp, fmi2FMUstate FMUstate) {
    Instance *c = comp;
    CHECK_INSTANCE(c, "fmi2SetFMUstate");
    FmuState *s = find_state(c, FMUstate);
    if (!s) {
        say(c, fmi2Error, "logStatusError", "fmi2SetFMUstate: %p is not an FMU state of this "
            "instance (NULL, freed, or from another instance)", FMUstate);
        return fmi2Error;
    }
    PyGILState_STATE g = P.GILEnsure();
    P.IncRef(s->state);
    PyObject *r = call(c, "fmi2SetFMUstate", c->set_state, tuple_of(1, s->state));
    int ok = r && P.IsTrue(r) > 0;
    if (r) P.DecRef(r);
    PyObject *mode = ok ? P.GetAttrString(c->bridge, "mode") : NULL;
    long long m = mode ? P.LongAsLongLong(mode) : -1;
    if (mode) P.DecRef(mode);
    P.ErrClear();
    read_kernel(c);
    P.GILRelease(g);
    if (!ok) return fmi2Error;
    /* the slave says which mode the state was taken in: 0 instantiated, 1 init, 2 step */
    c->state = m == 0 ? ST_INSTANTIATED : m == 1 ? ST_INIT : ST_STEP;
    c->have_t = 0;                          /* time may start anywhere again */
    return fmi2OK;
}

EXPORT fmi2Status fmi2FreeFMUstate(fmi2Component comp, fmi2FMUstate *FMUstate) {
    Instance *c = comp;
    CHECK_INSTANCE(c, "fmi2FreeFMUstate");
    if (!FMUstate || !*FMUstate) return fmi2OK;          /* FMI 2.0: NULL is ignored */
    FmuState **pp = &c->states;
    while (*pp && (void *)*pp != *FMUstate) pp = &(*pp)->next;
    if (!*pp) {
        say(c, fmi2Error, "logStatusError", "fmi2FreeFMUstate: %p is not an FMU state of "
            "this instance (freed already?)", *FMUstate);
        return fmi2Error;
    }
    FmuState *s = *pp;
    *pp = s->next;
    PyGILState_STATE g = P.GILEnsure();
    P.DecRef(s->state);
    if (s->bytes) P.DecRef(s->bytes);
    P.GILRelease(g);
    s->magic = 0;
    free(s);
    *FMUstate = NULL;
    return fmi2OK;
}

/* Serialised states: the bytes of the FMU's state format (uvms_fmi/state.py, docs/fmus.md:
 * a versioned header with a checksum, then arrays of numbers), made by the adapter once per
 * state: fmi2SerializedFMUstateSize keeps them on the state (a disturbance's is ~145 KB)
 * for the fmi2SerializeFMUstate that follows, which hands them over and drops them. Sets
 * *data, *n (the bytes stay owned by s->bytes); 0, or -1 with the reason logged. */
static int serialized(Instance *c, const char *fn, FmuState *s, char **data, Py_ssize_t *n) {
    if (!s->bytes) {
        P.IncRef(s->state);
        s->bytes = call(c, fn, c->serialize, tuple_of(1, s->state));
        if (!s->bytes) return -1;
    }
    if (P.BytesAsStringAndSize(s->bytes, data, n) != 0) {
        P.ErrClear();
        P.DecRef(s->bytes);
        s->bytes = NULL;
        say(c, fmi2Error, "logStatusError", "%s: the adapter gave no bytes", fn);
        return -1;
    }
    return 0;
}

EXPORT fmi2Status fmi2SerializedFMUstateSize(fmi2Component comp, fmi2FMUstate FMUstate,
                                             size_t *size) {
    Instance *c = comp;
    CHECK_INSTANCE(c, "fmi2SerializedFMUstateSize");
    FmuState *s = find_state(c, FMUstate);
    if (!s || !size) {
        say(c, fmi2Error, "logStatusError", "fmi2SerializedFMUstateSize: %s",
            !s ? "not an FMU state of this instance" : "the size pointer is NULL");
        return fmi2Error;
    }
    PyGILState_STATE g = P.GILEnsure();
    char *data;
    Py_ssize_t n = 0;
    int r = serialized(c, "fmi2SerializedFMUstateSize", s, &data, &n);
    P.GILRelease(g);
    if (r != 0) return fmi2Error;
    *size = (size_t)n;
    return fmi2OK;
}

EXPORT fmi2Status fmi2SerializeFMUstate(fmi2Component comp, fmi2FMUstate FMUstate,
                                        fmi2Byte serializedState[], size_t size) {
    Instance *c = comp;
    CHECK_INSTANCE(c, "fmi2SerializeFMUstate");
    FmuState *s = find_state(c, FMUstate);
    if (!s || !serializedState) {
        say(c, fmi2Error, "logStatusError", "fmi2SerializeFMUstate: %s",
            !s ? "not an FMU state of this instance" : "the buffer is NULL");
        return fmi2Error;
    }
    PyGILState_STATE g = P.GILEnsure();
    char *data;
    Py_ssize_t n = 0;
    fmi2Status st = fmi2Error;
    if (serialized(c, "fmi2SerializeFMUstate", s, &data, &n) == 0) {
        if ((size_t)n > size) {             /* kept: the host may ask again, larger */
            say(c, fmi2Error, "logStatusError", "fmi2SerializeFMUstate: the buffer has %zu "
                "bytes, the state needs %zu (ask fmi2SerializedFMUstateSize)", size,
                (size_t)n);
        } else {
            memcpy(serializedState, data, (size_t)n);
            P.DecRef(s->bytes);             /* handed over: the next call encodes anew */
            s->bytes = NULL;
            st = fmi2OK;
        }
    }
    P.GILRelease(g);
    return st;
}

/* The host's bytes go to the adapter's deserialize, which checks the header, the checksum,
 * the FMU's identity and every size before it reads a number, and returns None (the
 * reason logged) for anything else: no byte is ever run as code. */
EXPORT fmi2Status fmi2DeSerializeFMUstate(fmi2Component comp,
                                          const fmi2Byte serializedState[], size_t size,
                                          fmi2FMUstate *FMUstate) {
    Instance *c = comp;
    CHECK_INSTANCE(c, "fmi2DeSerializeFMUstate");
    if (!serializedState || !FMUstate || size > (size_t)PY_SSIZE_T_MAX) {
        say(c, fmi2Error, "logStatusError", "fmi2DeSerializeFMUstate: not a state of this "
            "FMU: %s", !serializedState ? "the serialized state is NULL"
                       : !FMUstate ? "the FMUstate pointer is NULL" : "too large");
        return fmi2Error;
    }
    PyGILState_STATE g = P.GILEnsure();
    PyObject *obj = call(c, "fmi2DeSerializeFMUstate", c->deserialize,
                         tuple_of(1, P.BytesFromStringAndSize(serializedState,
                                                              (Py_ssize_t)size)));
    if (obj == P.none) {                     /* refused: the adapter logged why */
        P.DecRef(obj);
        obj = NULL;
    }
    if (obj && !(*FMUstate = new_state(c, obj))) obj = NULL;
    P.GILRelease(g);
    return obj ? fmi2OK : fmi2Error;
}
