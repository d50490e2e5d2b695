/* iso_server: one FMU instance in its own process, served over a shared-memory channel
 * (iso_channel.h) to the co-simulation host's proxy (iso_proxy.c).
 *
 *   iso_server FD BINARY
 *
 * FD: an open descriptor of the channel's page (inherited), BINARY: the FMU's shared
 * library. The first request loads it (dlopen; the functions every run calls are required,
 * the others optional);
 * then each request is one FMI call on the one instance. The server ends on ISO_QUIT, when
 * the host process goes away (its parent changes), or with the FMU when the FMU crashes:
 * the host sees the process end and reports it; nothing of the host is touched. A thread
 * watches the host: when it is gone (this process re-parented) the server exits, even with
 * the FMU stuck in a call.
 */
#define _GNU_SOURCE
#include <dlfcn.h>
#include <errno.h>
#include <linux/futex.h>
#include <pthread.h>
#include <signal.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/mman.h>
#include <sys/stat.h>
#include <sys/syscall.h>
#include <sched.h>
#include <time.h>
#include <unistd.h>

#include "iso_channel.h"

typedef void *fmi2Component;
typedef unsigned int fmi2ValueReference;
typedef int fmi2Status;
typedef void (*logger_t)(void *, const char *, fmi2Status, const char *, const char *, ...);
typedef struct {
    logger_t logger;
    void *(*allocateMemory)(size_t, size_t);
    void (*freeMemory)(void *);
    void (*stepFinished)(void *, fmi2Status);
    void *componentEnvironment;
} fmi2CallbackFunctions;

static struct {
    fmi2Component (*instantiate)(const char *, int, const char *, const char *,
                                 const fmi2CallbackFunctions *, int, int);
    void (*free_instance)(fmi2Component);
    fmi2Status (*setup)(fmi2Component, int, double, double, int, double);
    fmi2Status (*enter_init)(fmi2Component);
    fmi2Status (*exit_init)(fmi2Component);
    fmi2Status (*terminate)(fmi2Component);
    fmi2Status (*reset)(fmi2Component);
    fmi2Status (*set_real)(fmi2Component, const fmi2ValueReference *, size_t, const double *);
    fmi2Status (*get_real)(fmi2Component, const fmi2ValueReference *, size_t, double *);
    fmi2Status (*set_integer)(fmi2Component, const fmi2ValueReference *, size_t, const int *);
    fmi2Status (*set_boolean)(fmi2Component, const fmi2ValueReference *, size_t, const int *);
    fmi2Status (*do_step)(fmi2Component, double, double, int);
} F;

static iso_header *H;
static fmi2Component C;
static pid_t PARENT;


static void note(int status, const char *category, const char *text)
{
    size_t lc = strlen(category) + 1, lt = strlen(text) + 1, need = 4 + lc + lt;
    if (need > ISO_MSG) {
        H->msg_dropped += 1;
        return;
    }
    if (H->msg_len + need > ISO_MSG) {       /* keep the latest: the oldest are dropped */
        H->msg_dropped += H->msg_count;
        H->msg_len = 0;
        H->msg_count = 0;
    }
    char *p = H->msg + H->msg_len;
    int32_t s = status;
    memcpy(p, &s, 4);
    memcpy(p + 4, category, lc);
    memcpy(p + 4 + lc, text, lt);
    H->msg_len += need;
    H->msg_count += 1;
}

static void logger(void *env, const char *name, fmi2Status status, const char *category,
                   const char *message, ...)
{
    char text[4096];
    va_list ap;
    (void)env; (void)name;
    va_start(ap, message);
    vsnprintf(text, sizeof text, message ? message : "", ap);
    va_end(ap);
    note(status, category ? category : "", text);
}

static const fmi2CallbackFunctions CALLBACKS = {logger, calloc, free, NULL, NULL};

/* the functions every run calls (orchestrator/fmi.py: REQUIRED): without one the FMU
 * cannot be run; the others may be left out (fmi.py's _Missing: a call of one is
 * fmi2Error with a logged message) */
static int load(const char *binary)
{
    void *lib = dlopen(binary, RTLD_NOW | RTLD_LOCAL);
    char text[ISO_TEXT];
    if (!lib) {
        snprintf(text, sizeof text, "cannot load the FMU binary: %s", dlerror());
        note(4, "isolation", text);
        return 4;
    }
    char lacking[ISO_TEXT] = "";
#define SYM(field, name, required)                                                    \
    do {                                                                              \
        *(void **)&F.field = dlsym(lib, name);                                        \
        if (!F.field && required) {                                                   \
            size_t at = strlen(lacking);                                              \
            snprintf(lacking + at, sizeof lacking - at, "%s%s", at ? ", " : "", name); \
        }                                                                             \
    } while (0)
    SYM(instantiate, "fmi2Instantiate", 1);
    SYM(free_instance, "fmi2FreeInstance", 1);
    SYM(setup, "fmi2SetupExperiment", 1);
    SYM(enter_init, "fmi2EnterInitializationMode", 1);
    SYM(exit_init, "fmi2ExitInitializationMode", 1);
    SYM(terminate, "fmi2Terminate", 1);
    SYM(set_real, "fmi2SetReal", 1);
    SYM(get_real, "fmi2GetReal", 1);
    SYM(do_step, "fmi2DoStep", 1);
    SYM(reset, "fmi2Reset", 0);
    SYM(set_integer, "fmi2SetInteger", 0);
    SYM(set_boolean, "fmi2SetBoolean", 0);
#undef SYM
    if (lacking[0]) {
        snprintf(text, sizeof text, "it lacks %s, which every FMI 2.0 co-simulation FMU "
                 "exports", lacking);
        note(4, "isolation", text);
        return 4;
    }
    return 0;
}

/* an optional function the library left out: fmi2Error, said as fmi.py's _Missing says it */
static int missing(const char *name)
{
    char text[128];
    snprintf(text, sizeof text, "the FMU's library has no %s", name);
    note(3, "logStatusError", text);
    return 3;
}

#define OPTIONAL(field, name, ...) (F.field ? F.field(__VA_ARGS__) : missing(name))

static int serve(int op, const char *binary)
{
    iso_areas a = iso_areas_of(H);
    int status = 0;
    size_t n = (size_t)H->n;
    H->failed_op = 0;
    if (op == ISO_NONE && !H->ready) {
        status = load(binary);
        H->ready = status ? -1 : 1;
        return status;
    }
    if (H->ready != 1 && op != ISO_QUIT)
        return 4;
    if (H->pending_set && C && op != ISO_FREE && op != ISO_QUIT) {
        H->pending_set = 0;
        status = F.set_real(C, a.set_vr, (size_t)H->n_set, a.set_real);
        if (status > 1) {
            H->failed_op = ISO_SET_REAL;
            return status;
        }
    }
    int s = 0;
    if (!C && op != ISO_INSTANTIATE && op != ISO_NONE && op != ISO_QUIT && op != ISO_FREE)
        return 4;
    switch (op) {
    case ISO_NONE: break;
    case ISO_INSTANTIATE:
        C = F.instantiate(H->text[0], 1, H->text[1], H->text[2], &CALLBACKS, 0, H->flag);
        s = C ? 0 : 4;
        break;
    case ISO_SETUP: s = F.setup(C, 0, 0.0, H->t, H->flag, H->h); break;
    case ISO_ENTER_INIT: s = F.enter_init(C); break;
    case ISO_EXIT_INIT: s = F.exit_init(C); break;
    case ISO_SET_REAL: s = F.set_real(C, a.vr, n, a.real); break;
    case ISO_GET_REAL:
        /* these references are the ones prefetched after each step from now on */
        memcpy(a.out_vr, a.vr, n * sizeof *a.vr);
        H->n_out = n;
        s = F.get_real(C, a.vr, n, a.real);
        break;
    case ISO_SET_INTEGER: s = OPTIONAL(set_integer, "fmi2SetInteger", C, a.vr, n, a.ints); break;
    case ISO_SET_BOOLEAN: s = OPTIONAL(set_boolean, "fmi2SetBoolean", C, a.vr, n, a.ints); break;
    case ISO_DO_STEP:
        s = F.do_step(C, H->t, H->h, 1);
        if (s <= 1 && H->n_out) {
            H->prefetch_status = F.get_real(C, a.out_vr, (size_t)H->n_out, a.out_real);
            H->prefetch_valid = H->prefetch_status <= 1;
        }
        break;
    case ISO_RESET: s = OPTIONAL(reset, "fmi2Reset", C); break;
    case ISO_TERMINATE: s = F.terminate(C); break;
    case ISO_FREE:
        if (C)
            F.free_instance(C);
        C = NULL;
        break;
    case ISO_QUIT: break;
    default: s = 4;
    }
    if (s > 1)
        H->failed_op = op;
    return s > status ? s : status;
}

/* the next request: a spin (iso_channel.h), then sleeps on the futex */
static void wait_request(uint32_t last)
{
    if (iso_spin_while(&H->req, last))
        return;
    for (;;) {
        atomic_store(&H->server_sleeping, 1);
        if (atomic_load(&H->req) != last) {
            atomic_store(&H->server_sleeping, 0);
            return;
        }
        struct timespec ts = {0, 200 * 1000 * 1000};
        syscall(SYS_futex, &H->req, FUTEX_WAIT, last, &ts, NULL, 0);
        atomic_store(&H->server_sleeping, 0);
        if (atomic_load_explicit(&H->req, memory_order_acquire) != last)
            return;
    }
}

/* the host gone (its process ended: this one is re-parented), this instance goes too, even
 * while the FMU is stuck in a call (a thread of its own; prctl's PDEATHSIG would follow the
 * host's thread that started this process, not the host) */
static void *watch_host(void *arg)
{
    (void)arg;
    for (;;) {
        struct timespec ts = {0, 200 * 1000 * 1000};
        nanosleep(&ts, NULL);
        if (getppid() != PARENT)
            _exit(0);
    }
    return NULL;
}

int main(int argc, char **argv)
{
    if (argc != 3) {
        fprintf(stderr, "usage: %s FD BINARY (started by the co-simulation host)\n", argv[0]);
        return 2;
    }
    PARENT = getppid();
    signal(SIGINT, SIG_IGN);        /* a terminal's Ctrl-C is the host's to act on */
    signal(SIGHUP, SIG_IGN);
    int fd = atoi(argv[1]);
    struct stat st;
    if (fstat(fd, &st) || (size_t)st.st_size < sizeof(iso_header)) {
        fprintf(stderr, "iso_server: descriptor %d is not a channel\n", fd);
        return 2;
    }
    H = mmap(NULL, (size_t)st.st_size, PROT_READ | PROT_WRITE, MAP_SHARED, fd, 0);
    if (H == MAP_FAILED || H->magic != ISO_MAGIC || H->version != ISO_VERSION ||
        iso_size(H->cap) > (size_t)st.st_size) {
        fprintf(stderr, "iso_server: descriptor %d is not a channel of this version\n", fd);
        return 2;
    }
    close(fd);
    pthread_t watcher;
    if (pthread_create(&watcher, NULL, watch_host, NULL) != 0) {
        fprintf(stderr, "iso_server: cannot start its watch of the host\n");
        return 2;
    }
    uint32_t last = atomic_load(&H->done);
    for (;;) {
        wait_request(last);
        uint32_t seq = atomic_load_explicit(&H->req, memory_order_acquire);
        int op = H->op;
        H->status = serve(op, argv[2]);
        atomic_store_explicit(&H->done, seq, memory_order_seq_cst);
        if (atomic_load(&H->master_sleeping))
            syscall(SYS_futex, &H->done, FUTEX_WAKE, 1, NULL, NULL, 0);
        last = seq;
        if (op == ISO_QUIT)
            return 0;
    }
}
