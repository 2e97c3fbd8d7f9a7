/* PieceFlight: an FMI 2.0 co-simulation FMU of one piece's flight after the discharge edge.
 *
 * State: the centre's position (x, z) and velocity (vx, vz) in the vertical plane of the belt,
 * x from the discharge edge, z up. Forces: gravity g along -z, air drag -drag_factor*|v|*v and
 * the external (jet) force (Fx, Fz), which the master holds over each doStep.
 * doStep(t, H) splits H into n = ceil(H / max_step) equal sub-steps h (one when max_step = 0)
 * and, per sub-step, holds the acceleration of its start:
 *     a = (F - drag_factor*|v|*v) / mass - g*e_z
 *     p += v*h + a*h^2/2,  v += a*h
 * (gravity, constant, is exact within a sub-step; drag is explicit) -- the scheme of flexsort's
 * native plant (hil/plant.py).
 *
 * Built by fmpy.build.build_platform_binary, which supplies the FMI 2.0 headers.
 * Value references: see modelDescription.xml (VR_* below).
 */
#include <math.h>
#include <stdio.h>
#include <string.h>

#include "fmi2Functions.h"

#define GUID "{3c5d9e0a-7b41-4f2e-9a1d-5e8c2b7f4a61}"

enum {
    VR_FX, VR_FZ, VR_MASS, VR_DRAG, VR_G, VR_X0, VR_Z0, VR_VX0, VR_VZ0, VR_MAX_STEP,
    VR_X, VR_Z, VR_VX, VR_VZ, N_VR
};

typedef enum { INSTANTIATED, INITIALIZATION, STEP, TERMINATED, FAILED } Phase;

/* Everything an instance is: copied whole by get/set/serialize FMU state. */
typedef struct {
    fmi2Real r[N_VR];
    fmi2Real time;
    Phase phase;
} State;

typedef struct {
    State s;
    fmi2CallbackFunctions cb;
    char name[64];
    fmi2Boolean logging;
} Instance;

static const fmi2Real START[N_VR] = {0, 0, 1, 0, 9.81, 0, 0, 0, 0, 0.001, 0, 0, 0, 0};

static void say(Instance *m, fmi2Status status, const char *category, const char *message) {
    if (m->cb.logger && (m->logging || status >= fmi2Error))
        m->cb.logger(m->cb.componentEnvironment, m->name, status, category, message);
}

static fmi2Status fail(Instance *m, const char *message) {
    say(m, fmi2Error, "logStatusError", message);
    return fmi2Error;
}

static void set_start(State *s) {
    memcpy(s->r, START, sizeof START);
    s->r[VR_X] = s->r[VR_X0];
    s->r[VR_Z] = s->r[VR_Z0];
    s->r[VR_VX] = s->r[VR_VX0];
    s->r[VR_VZ] = s->r[VR_VZ0];
    s->time = 0;
    s->phase = INSTANTIATED;
}

/* ---- inquiry, logging ----------------------------------------------------------------------- */

const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }
const char *fmi2GetVersion(void) { return fmi2Version; }

fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean loggingOn, size_t nCategories,
                               const fmi2String categories[]) {
    (void)nCategories;
    (void)categories;
    ((Instance *)c)->logging = loggingOn;
    return fmi2OK;
}

/* ---- creation, destruction ------------------------------------------------------------------ */

fmi2Component fmi2Instantiate(fmi2String instanceName, fmi2Type fmuType, fmi2String fmuGUID,
                              fmi2String fmuResourceLocation, const fmi2CallbackFunctions *functions,
                              fmi2Boolean visible, fmi2Boolean loggingOn) {
    (void)fmuResourceLocation;
    (void)visible;
    if (!functions || !functions->allocateMemory || !functions->freeMemory) return NULL;
    Instance *m = (Instance *)functions->allocateMemory(1, sizeof(Instance));
    if (!m) return NULL;
    m->cb = *functions;
    snprintf(m->name, sizeof m->name, "%s", instanceName ? instanceName : "PieceFlight");
    m->logging = loggingOn;
    set_start(&m->s);
    if (fmuType != fmi2CoSimulation) {
        fail(m, "PieceFlight is a co-simulation FMU only");
        functions->freeMemory(m);
        return NULL;
    }
    if (!fmuGUID || strcmp(fmuGUID, GUID) != 0) {
        fail(m, "GUID does not match this binary's modelDescription.xml");
        functions->freeMemory(m);
        return NULL;
    }
    return m;
}

void fmi2FreeInstance(fmi2Component c) {
    Instance *m = (Instance *)c;
    if (m) m->cb.freeMemory(m);
}

/* ---- initialization, termination, reset ----------------------------------------------------- */

fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean toleranceDefined, fmi2Real tolerance,
                               fmi2Real startTime, fmi2Boolean stopTimeDefined, fmi2Real stopTime) {
    (void)toleranceDefined;
    (void)tolerance;
    (void)stopTimeDefined;
    (void)stopTime;
    Instance *m = (Instance *)c;
    if (m->s.phase != INSTANTIATED) return fail(m, "fmi2SetupExperiment: only after fmi2Instantiate or fmi2Reset");
    m->s.time = startTime;
    return fmi2OK;
}

fmi2Status fmi2EnterInitializationMode(fmi2Component c) {
    Instance *m = (Instance *)c;
    if (m->s.phase != INSTANTIATED) return fail(m, "fmi2EnterInitializationMode: not in the instantiated state");
    m->s.phase = INITIALIZATION;
    return fmi2OK;
}

fmi2Status fmi2ExitInitializationMode(fmi2Component c) {
    Instance *m = (Instance *)c;
    fmi2Real *r = m->s.r;
    if (m->s.phase != INITIALIZATION) return fail(m, "fmi2ExitInitializationMode: not in initialization mode");
    if (!(r[VR_MASS] > 0) || !isfinite(r[VR_MASS])) return fail(m, "mass must be positive and finite");
    if (!(r[VR_DRAG] >= 0) || !isfinite(r[VR_DRAG])) return fail(m, "drag_factor must be >= 0 and finite");
    if (!(r[VR_MAX_STEP] >= 0) || !isfinite(r[VR_MAX_STEP])) return fail(m, "max_step must be >= 0 and finite");
    r[VR_X] = r[VR_X0];
    r[VR_Z] = r[VR_Z0];
    r[VR_VX] = r[VR_VX0];
    r[VR_VZ] = r[VR_VZ0];
    m->s.phase = STEP;
    return fmi2OK;
}

fmi2Status fmi2Terminate(fmi2Component c) {
    ((Instance *)c)->s.phase = TERMINATED;
    return fmi2OK;
}

fmi2Status fmi2Reset(fmi2Component c) {
    set_start(&((Instance *)c)->s);
    return fmi2OK;
}

/* ---- values --------------------------------------------------------------------------------- */

fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Real value[]) {
    Instance *m = (Instance *)c;
    for (size_t i = 0; i < nvr; i++) {
        if (vr[i] >= N_VR) return fail(m, "fmi2GetReal: unknown value reference");
        value[i] = m->s.r[vr[i]];
    }
    if (m->s.phase == INSTANTIATED || m->s.phase == INITIALIZATION) {  /* outputs: the start state */
        for (size_t i = 0; i < nvr; i++)
            if (vr[i] >= VR_X) value[i] = m->s.r[VR_X0 + (vr[i] - VR_X)];
    }
    return fmi2OK;
}

fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Real value[]) {
    Instance *m = (Instance *)c;
    for (size_t i = 0; i < nvr; i++) {
        fmi2ValueReference k = vr[i];
        if (k >= VR_X) return fail(m, "fmi2SetReal: outputs cannot be set");
        if (k > VR_FZ && m->s.phase != INSTANTIATED && m->s.phase != INITIALIZATION)
            return fail(m, "fmi2SetReal: parameters are fixed after initialization");
        m->s.r[k] = value[i];
    }
    return fmi2OK;
}

fmi2Status fmi2GetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Integer value[]) {
    (void)vr; (void)value;
    return nvr ? fail((Instance *)c, "PieceFlight has no Integer variables") : fmi2OK;
}

fmi2Status fmi2SetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Integer value[]) {
    (void)vr; (void)value;
    return nvr ? fail((Instance *)c, "PieceFlight has no Integer variables") : fmi2OK;
}

fmi2Status fmi2GetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Boolean value[]) {
    (void)vr; (void)value;
    return nvr ? fail((Instance *)c, "PieceFlight has no Boolean variables") : fmi2OK;
}

fmi2Status fmi2SetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Boolean value[]) {
    (void)vr; (void)value;
    return nvr ? fail((Instance *)c, "PieceFlight has no Boolean variables") : fmi2OK;
}

fmi2Status fmi2GetString(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2String value[]) {
    (void)vr; (void)value;
    return nvr ? fail((Instance *)c, "PieceFlight has no String variables") : fmi2OK;
}

fmi2Status fmi2SetString(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2String value[]) {
    (void)vr; (void)value;
    return nvr ? fail((Instance *)c, "PieceFlight has no String variables") : fmi2OK;
}

/* ---- FMU state: the whole State struct ------------------------------------------------------ */

fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *FMUstate) {
    Instance *m = (Instance *)c;
    if (!*FMUstate) *FMUstate = m->cb.allocateMemory(1, sizeof(State));
    if (!*FMUstate) return fail(m, "fmi2GetFMUstate: out of memory");
    memcpy(*FMUstate, &m->s, sizeof(State));
    return fmi2OK;
}

fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate FMUstate) {
    Instance *m = (Instance *)c;
    if (!FMUstate) return fail(m, "fmi2SetFMUstate: no state");
    memcpy(&m->s, FMUstate, sizeof(State));
    return fmi2OK;
}

fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *FMUstate) {
    Instance *m = (Instance *)c;
    if (FMUstate && *FMUstate) {
        m->cb.freeMemory(*FMUstate);
        *FMUstate = NULL;
    }
    return fmi2OK;
}

fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate FMUstate, size_t *size) {
    (void)c;
    (void)FMUstate;
    *size = sizeof(State);
    return fmi2OK;
}

fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate FMUstate, fmi2Byte serializedState[], size_t size) {
    Instance *m = (Instance *)c;
    if (size < sizeof(State)) return fail(m, "fmi2SerializeFMUstate: buffer too small");
    memcpy(serializedState, FMUstate, sizeof(State));
    return fmi2OK;
}

fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte serializedState[], size_t size,
                                   fmi2FMUstate *FMUstate) {
    Instance *m = (Instance *)c;
    if (size != sizeof(State)) return fail(m, "fmi2DeSerializeFMUstate: not a PieceFlight state");
    if (!*FMUstate) *FMUstate = m->cb.allocateMemory(1, sizeof(State));
    if (!*FMUstate) return fail(m, "fmi2DeSerializeFMUstate: out of memory");
    memcpy(*FMUstate, serializedState, sizeof(State));
    return fmi2OK;
}

fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference vUnknown_ref[], size_t nUnknown,
                                        const fmi2ValueReference vKnown_ref[], size_t nKnown,
                                        const fmi2Real dvKnown[], fmi2Real dvUnknown[]) {
    (void)vUnknown_ref; (void)nUnknown; (void)vKnown_ref; (void)nKnown; (void)dvKnown; (void)dvUnknown;
    return fail((Instance *)c, "fmi2GetDirectionalDerivative: not provided");
}

/* ---- co-simulation -------------------------------------------------------------------------- */

fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                       const fmi2Integer order[], const fmi2Real value[]) {
    (void)vr; (void)nvr; (void)order; (void)value;
    return fail((Instance *)c, "fmi2SetRealInputDerivatives: inputs are held constant over a step");
}

fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                        const fmi2Integer order[], fmi2Real value[]) {
    (void)vr; (void)nvr; (void)order; (void)value;
    return fail((Instance *)c, "fmi2GetRealOutputDerivatives: not provided");
}

fmi2Status fmi2DoStep(fmi2Component c, fmi2Real currentCommunicationPoint, fmi2Real communicationStepSize,
                      fmi2Boolean noSetFMUStatePriorToCurrentPoint) {
    (void)noSetFMUStatePriorToCurrentPoint;
    Instance *m = (Instance *)c;
    fmi2Real *r = m->s.r;
    if (m->s.phase != STEP) return fail(m, "fmi2DoStep: not initialized");
    if (!(communicationStepSize > 0)) return fail(m, "fmi2DoStep: the step size must be positive");
    long n = 1;
    if (r[VR_MAX_STEP] > 0) {
        n = (long)ceil(communicationStepSize / r[VR_MAX_STEP] - 1e-9);
        if (n < 1) n = 1;
    }
    const fmi2Real h = communicationStepSize / (fmi2Real)n;
    const fmi2Real k = r[VR_DRAG] / r[VR_MASS];
    const fmi2Real jx = r[VR_FX] / r[VR_MASS], jz = r[VR_FZ] / r[VR_MASS];
    fmi2Real x = r[VR_X], z = r[VR_Z], vx = r[VR_VX], vz = r[VR_VZ];
    for (long i = 0; i < n; i++) {
        const fmi2Real speed = hypot(vx, vz);
        const fmi2Real ax = -k * speed * vx + jx;
        const fmi2Real az = -k * speed * vz - r[VR_G] + jz;
        x = x + vx * h + 0.5 * ax * h * h;
        z = z + vz * h + 0.5 * az * h * h;
        vx = vx + ax * h;
        vz = vz + az * h;
    }
    if (!isfinite(x) || !isfinite(z) || !isfinite(vx) || !isfinite(vz)) {
        m->s.phase = FAILED;
        return fail(m, "fmi2DoStep: the state is no longer finite");
    }
    r[VR_X] = x;
    r[VR_Z] = z;
    r[VR_VX] = vx;
    r[VR_VZ] = vz;
    m->s.time = currentCommunicationPoint + communicationStepSize;
    return fmi2OK;
}

fmi2Status fmi2CancelStep(fmi2Component c) {
    return fail((Instance *)c, "fmi2CancelStep: doStep never runs asynchronously");
}

static fmi2Status no_status(fmi2Component c) {
    return fail((Instance *)c, "fmi2Get*Status: doStep never returns fmi2Pending");
}

fmi2Status fmi2GetStatus(fmi2Component c, const fmi2StatusKind s, fmi2Status *value) {
    (void)s; (void)value;
    return no_status(c);
}

fmi2Status fmi2GetRealStatus(fmi2Component c, const fmi2StatusKind s, fmi2Real *value) {
    Instance *m = (Instance *)c;
    if (s == fmi2LastSuccessfulTime) {
        *value = m->s.time;
        return fmi2OK;
    }
    return no_status(c);
}

fmi2Status fmi2GetIntegerStatus(fmi2Component c, const fmi2StatusKind s, fmi2Integer *value) {
    (void)s; (void)value;
    return no_status(c);
}

fmi2Status fmi2GetBooleanStatus(fmi2Component c, const fmi2StatusKind s, fmi2Boolean *value) {
    (void)s; (void)value;
    return no_status(c);
}

fmi2Status fmi2GetStringStatus(fmi2Component c, const fmi2StatusKind s, fmi2String *value) {
    (void)s; (void)value;
    return no_status(c);
}
