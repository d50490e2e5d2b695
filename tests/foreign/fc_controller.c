/* A foreign FMI 2.0 co-simulation FMU written in plain C, as another tool would export it:
 * a PD controller on the pose error with one scalar per channel.
 *
 * Value references (Real): 0..5 meas (the pose eta), 6..11 vel (its rate eta_dot),
 * 12..17 ref (the reference eta_d), 18..23 u (the command, body forces and moments),
 * 24 kp, 25 kd, 26 limit (|u| <= limit). Boolean: 0 enabled (false: u = 0).
 * The names, units and capability flags are in the modelDescription.xml that
 * tests/foreign/build_fc.py writes for each variant; the variants' behaviour is chosen at
 * compile time:
 *   FC_NO_STATE      no fmi2Get/Set/Free/SerializeFMUstate symbols at all
 *   FC_NO_OPTIONAL   no fmi2Reset, fmi2Get/SetInteger, fmi2SetBoolean symbols (functions
 *                    no run needs: a host loads it, and refuses only their calls)
 *   FC_NAN_AT=t      u[0] = NaN from the step that ends at t on
 *   FC_ERROR_AT=t    fmi2DoStep returns fmi2Error (with a logged message) from t on
 *   FC_FIXED_STEP=h  fmi2DoStep refuses any communication step other than h, exactly
 *   FC_NO_INSTANCE   fmi2Instantiate logs an error and returns NULL
 *   FC_NO_DOSTEP     no fmi2DoStep symbol (a broken export)
 */
#include <math.h>
#include <stddef.h>
#include <stdlib.h>
#include <string.h>

typedef void *fmi2Component;
typedef void *fmi2ComponentEnvironment;
typedef void *fmi2FMUstate;
typedef unsigned int fmi2ValueReference;
typedef double fmi2Real;
typedef int fmi2Integer;
typedef int fmi2Boolean;
typedef char fmi2Char;
typedef const fmi2Char *fmi2String;
typedef char fmi2Byte;
typedef enum { fmi2OK, fmi2Warning, fmi2Discard, fmi2Error, fmi2Fatal, fmi2Pending } fmi2Status;
typedef enum { fmi2ModelExchange, fmi2CoSimulation } fmi2Type;
typedef enum { fmi2DoStepStatus, fmi2PendingStatus, fmi2LastSuccessfulTime,
               fmi2Terminated } fmi2StatusKind;
typedef void (*fmi2CallbackLogger)(fmi2ComponentEnvironment, fmi2String, fmi2Status,
                                   fmi2String, fmi2String, ...);
typedef struct {
    fmi2CallbackLogger logger;
    void *(*allocateMemory)(size_t, size_t);
    void (*freeMemory)(void *);
    void (*stepFinished)(fmi2ComponentEnvironment, fmi2Status);
    fmi2ComponentEnvironment componentEnvironment;
} fmi2CallbackFunctions;

#define EXPORT __attribute__((visibility("default")))
#define NREAL 27
#define MEAS 0
#define VEL 6
#define REF 12
#define U 18
#define KP 24
#define KD 25
#define LIMIT 26

typedef struct {
    double r[NREAL];
    int enabled;
    double time;
    char name[64];
    fmi2CallbackFunctions cb;
} Model;

static void say(Model *m, fmi2Status st, const char *msg) {
    if (m->cb.logger)
        m->cb.logger(m->cb.componentEnvironment, m->name, st, st >= fmi2Error ? "logStatusError" : "logAll",
                     "%s", msg);
}

static void defaults(Model *m) {
    memset(m->r, 0, sizeof m->r);
    m->r[KP] = 20.0;
    m->r[KD] = 10.0;
    m->r[LIMIT] = 10.0;
    m->enabled = 1;
    m->time = 0.0;
}

static void outputs(Model *m) {
    for (int i = 0; i < 6; i++) {
        double u = m->r[KP] * (m->r[REF + i] - m->r[MEAS + i]) - m->r[KD] * m->r[VEL + i];
        if (u > m->r[LIMIT]) u = m->r[LIMIT];
        if (u < -m->r[LIMIT]) u = -m->r[LIMIT];
        m->r[U + i] = m->enabled ? u : 0.0;
    }
}

EXPORT const char *fmi2GetTypesPlatform(void) { return "default"; }
EXPORT const char *fmi2GetVersion(void) { return "2.0"; }

EXPORT fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean on, size_t n,
                                      const fmi2String cats[]) {
    (void)c; (void)on; (void)n; (void)cats;
    return fmi2OK;
}

EXPORT fmi2Component fmi2Instantiate(fmi2String name, fmi2Type type, fmi2String guid,
                                     fmi2String resources,
                                     const fmi2CallbackFunctions *cb, fmi2Boolean visible,
                                     fmi2Boolean logging) {
    (void)guid; (void)resources; (void)visible; (void)logging;
    if (type != fmi2CoSimulation) return NULL;
#ifdef FC_NO_INSTANCE
    if (cb && cb->logger)
        cb->logger(cb->componentEnvironment, name, fmi2Error, "logStatusError",
                   "no licence for this model on this host");
    return NULL;
#endif
    Model *m = calloc(1, sizeof(Model));
    if (!m) return NULL;
    strncpy(m->name, name ? name : "fc", sizeof m->name - 1);
    if (cb) m->cb = *cb;
    defaults(m);
    return m;
}

EXPORT void fmi2FreeInstance(fmi2Component c) { free(c); }

EXPORT fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean tol_defined, fmi2Real tol,
                                      fmi2Real start, fmi2Boolean stop_defined,
                                      fmi2Real stop) {
    (void)tol_defined; (void)tol; (void)stop_defined; (void)stop;
    ((Model *)c)->time = start;
    return fmi2OK;
}

EXPORT fmi2Status fmi2EnterInitializationMode(fmi2Component c) { (void)c; return fmi2OK; }

EXPORT fmi2Status fmi2ExitInitializationMode(fmi2Component c) {
    outputs((Model *)c);
    return fmi2OK;
}

EXPORT fmi2Status fmi2Terminate(fmi2Component c) { (void)c; return fmi2OK; }

#ifndef FC_NO_OPTIONAL
EXPORT fmi2Status fmi2Reset(fmi2Component c) {
    defaults((Model *)c);
    return fmi2OK;
}
#endif

EXPORT fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t n,
                              fmi2Real v[]) {
    Model *m = c;
    for (size_t i = 0; i < n; i++) {
        if (vr[i] >= NREAL) return fmi2Error;
        v[i] = m->r[vr[i]];
    }
    return fmi2OK;
}

EXPORT fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t n,
                              const fmi2Real v[]) {
    Model *m = c;
    for (size_t i = 0; i < n; i++) {
        if (vr[i] >= NREAL || (vr[i] >= U && vr[i] < U + 6)) return fmi2Error;
        m->r[vr[i]] = v[i];
    }
    return fmi2OK;
}

#ifndef FC_NO_OPTIONAL
EXPORT fmi2Status fmi2GetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t n,
                                 fmi2Integer v[]) {
    (void)c; (void)vr; (void)v;
    return n ? fmi2Error : fmi2OK;
}

EXPORT fmi2Status fmi2SetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t n,
                                 const fmi2Integer v[]) {
    (void)c; (void)vr; (void)v;
    return n ? fmi2Error : fmi2OK;
}

#endif

EXPORT fmi2Status fmi2GetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t n,
                                 fmi2Boolean v[]) {
    for (size_t i = 0; i < n; i++) {
        if (vr[i] != 0) return fmi2Error;
        v[i] = ((Model *)c)->enabled;
    }
    return fmi2OK;
}

#ifndef FC_NO_OPTIONAL
EXPORT fmi2Status fmi2SetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t n,
                                 const fmi2Boolean v[]) {
    for (size_t i = 0; i < n; i++) {
        if (vr[i] != 0) return fmi2Error;
        ((Model *)c)->enabled = v[i] != 0;
    }
    return fmi2OK;
}

#endif

EXPORT fmi2Status fmi2GetString(fmi2Component c, const fmi2ValueReference vr[], size_t n,
                                fmi2String v[]) {
    (void)c; (void)vr; (void)v;
    return n ? fmi2Error : fmi2OK;
}

EXPORT fmi2Status fmi2SetString(fmi2Component c, const fmi2ValueReference vr[], size_t n,
                                const fmi2String v[]) {
    (void)c; (void)vr; (void)v;
    return n ? fmi2Error : fmi2OK;
}

EXPORT fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference u[],
                                               size_t nu, const fmi2ValueReference z[],
                                               size_t nz, const fmi2Real du[], fmi2Real dz[]) {
    (void)c; (void)u; (void)nu; (void)z; (void)nz; (void)du; (void)dz;
    return fmi2Error;
}

EXPORT fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[],
                                              size_t n, const fmi2Integer order[],
                                              const fmi2Real v[]) {
    (void)c; (void)vr; (void)n; (void)order; (void)v;
    return fmi2Error;
}

EXPORT fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[],
                                               size_t n, const fmi2Integer order[],
                                               fmi2Real v[]) {
    (void)c; (void)vr; (void)n; (void)order; (void)v;
    return fmi2Error;
}

#ifndef FC_NO_DOSTEP
EXPORT fmi2Status fmi2DoStep(fmi2Component c, fmi2Real t, fmi2Real h, fmi2Boolean no_prior) {
    Model *m = c;
    (void)no_prior;
#ifdef FC_FIXED_STEP
    if (h != FC_FIXED_STEP) {
        say(m, fmi2Error, "this FMU runs at its fixed communication step only");
        return fmi2Error;
    }
#endif
#ifdef FC_ERROR_AT
    if (t + h >= FC_ERROR_AT - 1e-12) {
        say(m, fmi2Error, "solver failed: the model is outside its valid range");
        return fmi2Error;
    }
#endif
    outputs(m);
#ifdef FC_NAN_AT
    if (t + h >= FC_NAN_AT - 1e-12) m->r[U] = NAN;
#endif
    m->time = t + h;
    return fmi2OK;
}
#endif

EXPORT fmi2Status fmi2CancelStep(fmi2Component c) { (void)c; return fmi2Error; }

EXPORT fmi2Status fmi2GetStatus(fmi2Component c, const fmi2StatusKind s, fmi2Status *v) {
    (void)c; (void)s; (void)v;
    return fmi2Discard;
}

EXPORT fmi2Status fmi2GetRealStatus(fmi2Component c, const fmi2StatusKind s, fmi2Real *v) {
    if (s != fmi2LastSuccessfulTime) return fmi2Discard;
    *v = ((Model *)c)->time;
    return fmi2OK;
}

EXPORT fmi2Status fmi2GetIntegerStatus(fmi2Component c, const fmi2StatusKind s,
                                       fmi2Integer *v) {
    (void)c; (void)s; (void)v;
    return fmi2Discard;
}

EXPORT fmi2Status fmi2GetBooleanStatus(fmi2Component c, const fmi2StatusKind s,
                                       fmi2Boolean *v) {
    (void)c; (void)s; (void)v;
    return fmi2Discard;
}

EXPORT fmi2Status fmi2GetStringStatus(fmi2Component c, const fmi2StatusKind s, fmi2String *v) {
    (void)c; (void)s; (void)v;
    return fmi2Discard;
}

#ifndef FC_NO_STATE
EXPORT fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *state) {
    Model *copy = malloc(sizeof(Model));
    if (!copy) return fmi2Error;
    *copy = *(Model *)c;
    *state = copy;
    return fmi2OK;
}

EXPORT fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate state) {
    Model *m = c;
    fmi2CallbackFunctions cb = m->cb;
    *m = *(Model *)state;
    m->cb = cb;
    return fmi2OK;
}

EXPORT fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *state) {
    (void)c;
    free(*state);
    *state = NULL;
    return fmi2OK;
}

EXPORT fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate state,
                                             size_t *size) {
    (void)c; (void)state;
    *size = sizeof(Model);
    return fmi2OK;
}

EXPORT fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate state, fmi2Byte out[],
                                        size_t size) {
    (void)c;
    if (size < sizeof(Model)) return fmi2Error;
    memcpy(out, state, sizeof(Model));
    return fmi2OK;
}

EXPORT fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte in[], size_t size,
                                          fmi2FMUstate *state) {
    (void)c;
    if (size != sizeof(Model)) return fmi2Error;
    Model *m = malloc(sizeof(Model));
    if (!m) return fmi2Error;
    memcpy(m, in, sizeof(Model));
    *state = m;
    return fmi2OK;
}
#endif
