/* A foreign FMU in plain C, as another tool would export it (FMI 2.0 co-simulation, no
 * Python): a PD controller on the pose, tau = -kp (eta - eta_d) - kd eta_dot, for a 6-DOF
 * vehicle, with a misbehaviour chosen by its Integer parameter `misbehave`:
 *   0 none, 1 hang in fmi2DoStep from t >= t_bad (sleeps forever),
 *   2 segfault in fmi2DoStep at t >= t_bad, 3 return fmi2Error there,
 *   4 hang in fmi2Terminate (sleeps forever);
 * and `busy` (s): wall time spent in every fmi2DoStep (a slow FMU).
 * Variables (value references): eta[1..6] 0-5, eta_dot[1..6] 6-11, eta_d[1..6] 12-17
 * (inputs), tau[1..6] 18-23 (output), kp 24, kd 25, t_bad 26, busy 27 (parameters),
 * misbehave 28 (Integer parameter). Built by tests/foreign/build_iso.py. */
#include <stdarg.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>
#include <unistd.h>

#define EXPORT __attribute__((visibility("default")))
#define N 6
#define NR 28

typedef void *fmi2Component;
typedef unsigned int fmi2ValueReference;
typedef int fmi2Status;
typedef void (*logger_t)(void *, const char *, fmi2Status, const char *, const char *, ...);
typedef struct {
    logger_t logger;
    void *(*allocateMemory)(size_t, size_t);
    void (*freeMemory)(void *);
    void (*stepFinished)(void *, fmi2Status);
    void *env;
} fmi2CallbackFunctions;

typedef struct {
    double r[NR];
    int misbehave;
    char name[128];
    fmi2CallbackFunctions cb;
} Ctrl;

enum { ETA = 0, ETA_DOT = 6, ETA_D = 12, TAU = 18, KP = 24, KD = 25, T_BAD = 26, BUSY = 27,
       MISBEHAVE = 28 };

static void outputs(Ctrl *c)
{
    for (int i = 0; i < N; i++)
        c->r[TAU + i] = -c->r[KP] * (c->r[ETA + i] - c->r[ETA_D + i])
                        - c->r[KD] * c->r[ETA_DOT + i];
}

static void say(Ctrl *c, fmi2Status s, const char *msg)
{
    if (c->cb.logger)
        c->cb.logger(c->cb.env, c->name, s, "error", "%s", msg);
}

EXPORT const char *fmi2GetTypesPlatform(void) { return "default"; }
EXPORT const char *fmi2GetVersion(void) { return "2.0"; }

EXPORT fmi2Component fmi2Instantiate(const char *name, int type, const char *guid,
                                     const char *resources, const fmi2CallbackFunctions *cb,
                                     int visible, int logging)
{
    (void)type; (void)guid; (void)resources; (void)visible; (void)logging;
    Ctrl *c = calloc(1, sizeof *c);
    if (!c)
        return NULL;
    strncpy(c->name, name ? name : "", sizeof c->name - 1);
    if (cb)
        c->cb = *cb;
    c->r[KP] = 60.0;
    c->r[KD] = 80.0;
    c->r[T_BAD] = 1.0;
    return c;
}

EXPORT void fmi2FreeInstance(fmi2Component c) { free(c); }
EXPORT fmi2Status fmi2SetDebugLogging(fmi2Component c, int on, size_t n, const char *const *k)
{ (void)c; (void)on; (void)n; (void)k; return 0; }
EXPORT fmi2Status fmi2SetupExperiment(fmi2Component c, int td, double tol, double t0, int sd,
                                      double t1)
{ (void)c; (void)td; (void)tol; (void)t0; (void)sd; (void)t1; return 0; }
EXPORT fmi2Status fmi2EnterInitializationMode(fmi2Component c) { (void)c; return 0; }
EXPORT fmi2Status fmi2ExitInitializationMode(fmi2Component c) { outputs(c); return 0; }
EXPORT fmi2Status fmi2Terminate(fmi2Component c)
{
    if (((Ctrl *)c)->misbehave == 4)
        for (;;)
            sleep(1000);
    return 0;
}
EXPORT fmi2Status fmi2Reset(fmi2Component c)
{
    Ctrl *k = c;
    fmi2CallbackFunctions cb = k->cb;
    char name[128];
    memcpy(name, k->name, sizeof name);
    memset(k, 0, sizeof *k);
    k->cb = cb;
    memcpy(k->name, name, sizeof name);
    k->r[KP] = 60.0;
    k->r[KD] = 80.0;
    k->r[T_BAD] = 1.0;
    return 0;
}

EXPORT fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference *vr, size_t n,
                              double *v)
{
    Ctrl *k = c;
    for (size_t i = 0; i < n; i++) {
        if (vr[i] >= NR)
            return 3;
        v[i] = k->r[vr[i]];
    }
    return 0;
}

EXPORT fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference *vr, size_t n,
                              const double *v)
{
    Ctrl *k = c;
    for (size_t i = 0; i < n; i++) {
        if (vr[i] >= NR || (vr[i] >= TAU && vr[i] < TAU + N))
            return 3;
        k->r[vr[i]] = v[i];
    }
    outputs(k);
    return 0;
}

EXPORT fmi2Status fmi2GetInteger(fmi2Component c, const fmi2ValueReference *vr, size_t n,
                                 int *v)
{
    for (size_t i = 0; i < n; i++) {
        if (vr[i] != MISBEHAVE)
            return 3;
        v[i] = ((Ctrl *)c)->misbehave;
    }
    return 0;
}

EXPORT fmi2Status fmi2SetInteger(fmi2Component c, const fmi2ValueReference *vr, size_t n,
                                 const int *v)
{
    for (size_t i = 0; i < n; i++) {
        if (vr[i] != MISBEHAVE)
            return 3;
        ((Ctrl *)c)->misbehave = v[i];
    }
    return 0;
}

EXPORT fmi2Status fmi2GetBoolean(fmi2Component c, const fmi2ValueReference *vr, size_t n, int *v)
{ (void)c; (void)vr; (void)v; return n ? 3 : 0; }
EXPORT fmi2Status fmi2SetBoolean(fmi2Component c, const fmi2ValueReference *vr, size_t n,
                                 const int *v)
{ (void)c; (void)vr; (void)v; return n ? 3 : 0; }
EXPORT fmi2Status fmi2GetString(fmi2Component c, const fmi2ValueReference *vr, size_t n,
                                const char **v)
{ (void)c; (void)vr; (void)v; return n ? 3 : 0; }
EXPORT fmi2Status fmi2SetString(fmi2Component c, const fmi2ValueReference *vr, size_t n,
                                const char *const *v)
{ (void)c; (void)vr; (void)v; return n ? 3 : 0; }

static void busy_wait(double s)
{
    struct timespec a, b;
    clock_gettime(CLOCK_MONOTONIC, &a);
    do
        clock_gettime(CLOCK_MONOTONIC, &b);
    while ((b.tv_sec - a.tv_sec) + 1e-9 * (b.tv_nsec - a.tv_nsec) < s);
}

EXPORT fmi2Status fmi2DoStep(fmi2Component c, double t, double h, int no_prior)
{
    Ctrl *k = c;
    (void)h; (void)no_prior;
    if (k->r[BUSY] > 0)
        busy_wait(k->r[BUSY]);
    if (t >= k->r[T_BAD]) {
        switch (k->misbehave) {
        case 1:
            for (;;)
                usleep(100000);
        case 2:
            *(volatile int *)0 = 1;
            break;
        case 3:
            say(k, 3, "iso_controller: the error asked for by misbehave = 3");
            return 3;
        }
    }
    outputs(k);
    return 0;
}

/* the optional parts: refused (canGetAndSetFMUstate="false" ... in the description) */
EXPORT fmi2Status fmi2GetFMUstate(fmi2Component c, void **s) { (void)c; (void)s; return 3; }
EXPORT fmi2Status fmi2SetFMUstate(fmi2Component c, void *s) { (void)c; (void)s; return 3; }
EXPORT fmi2Status fmi2FreeFMUstate(fmi2Component c, void **s) { (void)c; (void)s; return 3; }
EXPORT fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, void *s, size_t *n)
{ (void)c; (void)s; (void)n; return 3; }
EXPORT fmi2Status fmi2SerializeFMUstate(fmi2Component c, void *s, char *b, size_t n)
{ (void)c; (void)s; (void)b; (void)n; return 3; }
EXPORT fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const char *b, size_t n, void **s)
{ (void)c; (void)b; (void)n; (void)s; return 3; }
EXPORT fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference *a,
                                               size_t na, const fmi2ValueReference *b,
                                               size_t nb, const double *dv, double *dz)
{ (void)c; (void)a; (void)na; (void)b; (void)nb; (void)dv; (void)dz; return 3; }
EXPORT fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference *vr,
                                              size_t n, const int *o, const double *v)
{ (void)c; (void)vr; (void)n; (void)o; (void)v; return 3; }
EXPORT fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference *vr,
                                               size_t n, const int *o, double *v)
{ (void)c; (void)vr; (void)n; (void)o; (void)v; return 3; }
EXPORT fmi2Status fmi2CancelStep(fmi2Component c) { (void)c; return 3; }
EXPORT fmi2Status fmi2GetStatus(fmi2Component c, int s, int *v) { (void)c; (void)s; (void)v; return 3; }
EXPORT fmi2Status fmi2GetRealStatus(fmi2Component c, int s, double *v) { (void)c; (void)s; (void)v; return 3; }
EXPORT fmi2Status fmi2GetIntegerStatus(fmi2Component c, int s, int *v) { (void)c; (void)s; (void)v; return 3; }
EXPORT fmi2Status fmi2GetBooleanStatus(fmi2Component c, int s, int *v) { (void)c; (void)s; (void)v; return 3; }
EXPORT fmi2Status fmi2GetStringStatus(fmi2Component c, int s, const char **v) { (void)c; (void)s; (void)v; return 3; }
