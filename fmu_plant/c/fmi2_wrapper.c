/* Generic FMI 2.0 wrapper (Co-Simulation and Model Exchange) around core.c.
 * Never edited per model. Every entry point checks its instance pointer, its
 * call sequence (phase masks below), value references, null pointers and
 * non-finite values, and answers fmi2Error with a log message instead of
 * crashing.
 */
#include <math.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi2Functions.h"
#include "core.h"

typedef struct {
    Core core; /* first member: plain data + caches */
    fmi2Type type;
    fmi2CallbackFunctions callbacks;
} Instance2;

#define ALL_PHASES 0xff
#define BEFORE_INIT_END (PHASE_INSTANTIATED | PHASE_INITIALIZATION)
#define RUNNING (PHASE_STEP | PHASE_EVENT | PHASE_CONTINUOUS)

static fmi2Status to_fmi2(CoreStatus s) {
    switch (s) {
    case CORE_OK: return fmi2OK;
    case CORE_WARNING: return fmi2Warning;
    case CORE_DISCARD: return fmi2Discard;
    case CORE_ERROR: return fmi2Error;
    default: return fmi2Fatal;
    }
}

/* The FMI 2 logger takes a printf format; importers that cannot read varargs
 * (ctypes callbacks, for one) only see the format, so a message is formatted
 * here and passed as the format with every '%' doubled. */
static void emit2(const fmi2CallbackFunctions *cb, const char *name, fmi2Status status, const char *category,
                  const char *fmt, ...) {
    char message[1024], escaped[2048];
    size_t j = 0;
    va_list ap;
    if (!cb || !cb->logger) return;
    va_start(ap, fmt);
    vsnprintf(message, sizeof message, fmt, ap);
    va_end(ap);
    for (size_t i = 0; message[i] && j + 2 < sizeof escaped; i++) {
        if (message[i] == '%') escaped[j++] = '%';
        escaped[j++] = message[i];
    }
    escaped[j] = '\0';
    cb->logger(cb->componentEnvironment, name ? name : "?", status, category, escaped);
}

static void logger2(void *env, int status, const char *category, const char *message) {
    Instance2 *inst = (Instance2 *)env;
    emit2(&inst->callbacks, inst->core.name, (fmi2Status)status, category, "%s", message);
}

/* Checks the instance and the call sequence; on failure logs and returns NULL. */
static Instance2 *enter(fmi2Component c, int allowed, const char *function) {
    Instance2 *inst = (Instance2 *)c;
    if (!inst) return NULL;
    if (inst->core.s.magic != STATE_MAGIC) return NULL;
    if (!core_phase_allowed(&inst->core, allowed, function)) return NULL;
    return inst;
}

static fmi2Status fail(Instance2 *inst, CoreStatus s) {
    if (s >= CORE_ERROR && inst) inst->core.s.phase = PHASE_ERROR;
    return to_fmi2(s);
}

const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }
const char *fmi2GetVersion(void) { return fmi2Version; }

fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean loggingOn, size_t nCategories,
                               const fmi2String categories[]) {
    Instance2 *inst = enter(c, ALL_PHASES, "fmi2SetDebugLogging");
    (void)categories;
    if (!inst) return fmi2Error;
    if (nCategories > 0 && !categories) {
        core_log(&inst->core, CORE_ERROR, "logStatusError", "fmi2SetDebugLogging: null categories");
        return fmi2Error;
    }
    inst->core.logging_on = loggingOn ? 1 : 0;
    return fmi2OK;
}

fmi2Component fmi2Instantiate(fmi2String instanceName, fmi2Type fmuType, fmi2String fmuGUID,
                              fmi2String fmuResourceLocation, const fmi2CallbackFunctions *functions,
                              fmi2Boolean visible, fmi2Boolean loggingOn) {
    Instance2 *inst;
    (void)fmuResourceLocation;
    (void)visible;
    if (!functions || !functions->logger) return NULL; /* FMI 2 requires a logger */
    if (!instanceName || !instanceName[0]) {
        emit2(functions, "?", fmi2Error, "logStatusError",
                          "fmi2Instantiate: expected a non-empty instance name");
        return NULL;
    }
    if (!fmuGUID || strcmp(fmuGUID, MODEL_GUID) != 0) {
        emit2(functions, instanceName, fmi2Error, "logStatusError",
                          "fmi2Instantiate: expected GUID %s, got %s", MODEL_GUID, fmuGUID ? fmuGUID : "(null)");
        return NULL;
    }
    if (fmuType != fmi2CoSimulation && fmuType != fmi2ModelExchange) {
        emit2(functions, instanceName, fmi2Error, "logStatusError",
                          "fmi2Instantiate: unknown FMU type %d", (int)fmuType);
        return NULL;
    }
#ifdef CORE_CO_SIMULATION_ONLY
    if (fmuType != fmi2CoSimulation) {
        emit2(functions, instanceName, fmi2Error, "logStatusError",
              "fmi2Instantiate: this FMU is Co-Simulation only (a discrete-time block), got fmuType %d", (int)fmuType);
        return NULL;
    }
#endif
    inst = (Instance2 *)calloc(1, sizeof *inst);
    if (!inst) {
        emit2(functions, instanceName, fmi2Fatal, "logStatusFatal",
                          "fmi2Instantiate: out of memory");
        return NULL;
    }
    inst->callbacks = *functions;
    inst->type = fmuType;
    core_reset(&inst->core, instanceName, logger2, inst, loggingOn ? 1 : 0);
    return inst;
}

void fmi2FreeInstance(fmi2Component c) {
    Instance2 *inst = (Instance2 *)c;
    if (!inst || inst->core.s.magic != STATE_MAGIC) return;
    core_free_states(&inst->core); /* the states the importer did not free */
    inst->core.s.magic = 0;
    free(inst);
}

fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean toleranceDefined, fmi2Real tolerance,
                               fmi2Real startTime, fmi2Boolean stopTimeDefined, fmi2Real stopTime) {
    Instance2 *inst = enter(c, PHASE_INSTANTIATED, "fmi2SetupExperiment");
    (void)toleranceDefined;
    (void)tolerance;
    if (!inst) return fmi2Error;
    if (!isfinite(startTime) || (stopTimeDefined && !(stopTime >= startTime))) {
        core_log(&inst->core, CORE_ERROR, "logStatusError",
                 "fmi2SetupExperiment: expected finite startTime <= stopTime, got %g, %g", startTime, stopTime);
        return fmi2Error;
    }
    inst->core.s.time = startTime;
    return fmi2OK;
}

fmi2Status fmi2EnterInitializationMode(fmi2Component c) {
    Instance2 *inst = enter(c, PHASE_INSTANTIATED, "fmi2EnterInitializationMode");
    if (!inst) return fmi2Error;
    inst->core.s.phase = PHASE_INITIALIZATION;
    return to_fmi2(core_initialize(&inst->core));
}

fmi2Status fmi2ExitInitializationMode(fmi2Component c) {
    Instance2 *inst = enter(c, PHASE_INITIALIZATION, "fmi2ExitInitializationMode");
    CoreStatus s;
    if (!inst) return fmi2Error;
    s = core_initialize(&inst->core); /* parameters may have changed in initialization mode */
    if (s != CORE_OK) return fail(inst, s);
    inst->core.s.phase = inst->type == fmi2CoSimulation ? PHASE_STEP : PHASE_EVENT;
    return fmi2OK;
}

fmi2Status fmi2Terminate(fmi2Component c) {
    Instance2 *inst = enter(c, RUNNING | PHASE_STEP_FAILED, "fmi2Terminate");
    if (!inst) return fmi2Error;
    inst->core.s.phase = PHASE_TERMINATED;
    return fmi2OK;
}

fmi2Status fmi2Reset(fmi2Component c) {
    Instance2 *inst = enter(c, ALL_PHASES, "fmi2Reset");
    if (!inst) return fmi2Error;
    core_restart(&inst->core);
    return fmi2OK;
}

/* The FMI 2.0 state tables: no fmi2Get* in the instantiated state; no
 * fmi2SetInteger/Boolean/String in continuous-time mode. */
#define GET_ALLOWED (PHASE_INITIALIZATION | RUNNING | PHASE_TERMINATED | PHASE_STEP_FAILED | PHASE_ERROR)
#define SET_ALLOWED (BEFORE_INIT_END | RUNNING)
#define SET_DISCRETE_ALLOWED (BEFORE_INIT_END | PHASE_EVENT | PHASE_STEP)

fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Real value[]) {
    Instance2 *inst = enter(c, GET_ALLOWED, "fmi2GetReal");
    CoreStatus s;
    if (!inst) return fmi2Error;
    s = core_check_vrs(&inst->core, vr, nvr, value, "fmi2GetReal");
    if (s != CORE_OK) return to_fmi2(s);
    for (size_t i = 0; i < nvr; i++) {
        s = core_get_real(&inst->core, vr[i], &value[i]);
        if (s != CORE_OK) return to_fmi2(s);
    }
    return fmi2OK;
}

fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Real value[]) {
    Instance2 *inst = enter(c, SET_ALLOWED, "fmi2SetReal");
    CoreStatus s;
    if (!inst) return fmi2Error;
    s = core_check_vrs(&inst->core, vr, nvr, value, "fmi2SetReal");
    if (s != CORE_OK) return to_fmi2(s);
    for (size_t i = 0; i < nvr; i++) {
        unsigned char kind = MODEL_VARS[vr[i]].kind;
        if (kind == KIND_PARAMETER && MODEL_VARS[vr[i]].variability == VAR_TUNABLE &&
            (inst->core.s.phase & PHASE_CONTINUOUS)) {
            core_log(&inst->core, CORE_ERROR, "logStatusError",
                     "fmi2SetReal: tunable parameter %s can only change in event mode", MODEL_VAR_NAMES[vr[i]]);
            return fmi2Error;
        }
        s = core_set_real(&inst->core, vr[i], value[i]);
        if (s != CORE_OK) return to_fmi2(s);
    }
    return fmi2OK;
}

static fmi2Status no_variables(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const void *value,
                               const char *function, int allowed) {
    Instance2 *inst = enter(c, allowed, function);
    if (!inst) return fmi2Error;
    if (nvr == 0) return fmi2OK;
    if (!vr || !value) {
        core_log(&inst->core, CORE_ERROR, "logStatusError", "%s: null pointer", function);
        return fmi2Error;
    }
    core_log(&inst->core, CORE_ERROR, "logStatusError", "%s: unknown value reference %u (this FMU has only Real variables)",
             function, vr[0]);
    return fmi2Error;
}

fmi2Status fmi2GetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Integer value[]) {
    return no_variables(c, vr, nvr, value, "fmi2GetInteger", GET_ALLOWED);
}
fmi2Status fmi2GetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Boolean value[]) {
    return no_variables(c, vr, nvr, value, "fmi2GetBoolean", GET_ALLOWED);
}
fmi2Status fmi2GetString(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2String value[]) {
    return no_variables(c, vr, nvr, value, "fmi2GetString", GET_ALLOWED);
}
fmi2Status fmi2SetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Integer value[]) {
    return no_variables(c, vr, nvr, value, "fmi2SetInteger", SET_DISCRETE_ALLOWED);
}
fmi2Status fmi2SetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Boolean value[]) {
    return no_variables(c, vr, nvr, value, "fmi2SetBoolean", SET_DISCRETE_ALLOWED);
}
fmi2Status fmi2SetString(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2String value[]) {
    return no_variables(c, vr, nvr, value, "fmi2SetString", SET_DISCRETE_ALLOWED);
}

/* ---- FMU state ---------------------------------------------------------- */

/* FMI 2.0 allows the state functions in every state of an instance, the error
 * state included (restoring a saved state is the way to go on). A state is
 * checked in full (core_state_problem) wherever it comes in, and must have a
 * phase that exists for the instance's interface type. */
static int state_fits(const Instance2 *inst, const CoreState *s) {
    if (inst->type == fmi2ModelExchange) return !(s->phase & (PHASE_STEP | PHASE_STEP_FAILED));
    return !(s->phase & (PHASE_EVENT | PHASE_CONTINUOUS));
}

/* Logs and returns 0 unless FMUstate is a complete state of this FMU. */
static int check_state(Instance2 *inst, const void *FMUstate, const char *function) {
    const char *problem = core_state_problem((const CoreState *)FMUstate);
    if (problem) {
        core_log(&inst->core, CORE_ERROR, "logStatusError", "%s: not a state of this FMU: %s", function, problem);
        return 0;
    }
    return 1;
}

fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *FMUstate) {
    Instance2 *inst = enter(c, ALL_PHASES, "fmi2GetFMUstate");
    CoreState *copy;
    if (!inst) return fmi2Error;
    if (!FMUstate) {
        core_log(&inst->core, CORE_ERROR, "logStatusError", "fmi2GetFMUstate: null pointer");
        return fmi2Error;
    }
    if (*FMUstate && !core_state_owned(&inst->core, *FMUstate)) {
        core_log(&inst->core, CORE_ERROR, "logStatusError",
                 "fmi2GetFMUstate: *FMUstate is neither NULL nor a state of this instance");
        return fmi2Error;
    }
    copy = *FMUstate ? (CoreState *)*FMUstate : core_state_new(&inst->core);
    if (!copy) {
        core_log(&inst->core, CORE_ERROR, "logStatusError", "fmi2GetFMUstate: out of memory");
        return fmi2Error;
    }
    *copy = inst->core.s;
    *FMUstate = copy;
    return fmi2OK;
}

fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate FMUstate) {
    Instance2 *inst = enter(c, ALL_PHASES, "fmi2SetFMUstate");
    const CoreState *s = (const CoreState *)FMUstate;
    if (!inst) return fmi2Error;
    if (!check_state(inst, s, "fmi2SetFMUstate")) return fmi2Error;
    if (!state_fits(inst, s)) {
        core_log(&inst->core, CORE_ERROR, "logStatusError",
                 "fmi2SetFMUstate: the state (phase %d) belongs to an instance of the other interface type "
                 "(Co-Simulation / Model Exchange)", s->phase);
        return fmi2Error;
    }
    inst->core.s = *s;
    core_invalidate(&inst->core);
    return fmi2OK;
}

fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *FMUstate) {
    Instance2 *inst = enter(c, ALL_PHASES, "fmi2FreeFMUstate");
    if (!inst) return fmi2Error;
    if (!FMUstate || !*FMUstate) return fmi2OK;
    if (!core_state_free(&inst->core, *FMUstate)) {
        core_log(&inst->core, CORE_ERROR, "logStatusError", "fmi2FreeFMUstate: not a state of this instance");
        return fmi2Error;
    }
    *FMUstate = NULL;
    return fmi2OK;
}

fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate FMUstate, size_t *size) {
    Instance2 *inst = enter(c, ALL_PHASES, "fmi2SerializedFMUstateSize");
    if (!inst) return fmi2Error;
    if (!size) {
        core_log(&inst->core, CORE_ERROR, "logStatusError", "fmi2SerializedFMUstateSize: null pointer");
        return fmi2Error;
    }
    if (!check_state(inst, FMUstate, "fmi2SerializedFMUstateSize")) return fmi2Error;
    *size = sizeof(CoreState);
    return fmi2OK;
}

fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate FMUstate, fmi2Byte serializedState[], size_t size) {
    Instance2 *inst = enter(c, ALL_PHASES, "fmi2SerializeFMUstate");
    if (!inst) return fmi2Error;
    if (!serializedState || size < sizeof(CoreState)) {
        core_log(&inst->core, CORE_ERROR, "logStatusError",
                 "fmi2SerializeFMUstate: expected a buffer of %zu bytes, got %zu", sizeof(CoreState), size);
        return fmi2Error;
    }
    if (!check_state(inst, FMUstate, "fmi2SerializeFMUstate")) return fmi2Error;
    memcpy(serializedState, FMUstate, sizeof(CoreState));
    return fmi2OK;
}

fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte serializedState[], size_t size,
                                   fmi2FMUstate *FMUstate) {
    Instance2 *inst = enter(c, ALL_PHASES, "fmi2DeSerializeFMUstate");
    CoreState tmp, *target;
    if (!inst) return fmi2Error;
    if (!serializedState || !FMUstate || size != sizeof(CoreState)) {
        core_log(&inst->core, CORE_ERROR, "logStatusError",
                 "fmi2DeSerializeFMUstate: expected %zu bytes and a state pointer, got %zu", sizeof(CoreState), size);
        return fmi2Error;
    }
    memcpy(&tmp, serializedState, sizeof tmp);
    if (!check_state(inst, &tmp, "fmi2DeSerializeFMUstate")) return fmi2Error;
    if (*FMUstate && !core_state_owned(&inst->core, *FMUstate)) {
        core_log(&inst->core, CORE_ERROR, "logStatusError",
                 "fmi2DeSerializeFMUstate: *FMUstate is neither NULL nor a state of this instance");
        return fmi2Error;
    }
    target = *FMUstate ? (CoreState *)*FMUstate : core_state_new(&inst->core);
    if (!target) {
        core_log(&inst->core, CORE_ERROR, "logStatusError", "fmi2DeSerializeFMUstate: out of memory");
        return fmi2Error;
    }
    *target = tmp;
    *FMUstate = target;
    return fmi2OK;
}

fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference vUnknown_ref[], size_t nUnknown,
                                        const fmi2ValueReference vKnown_ref[], size_t nKnown,
                                        const fmi2Real dvKnown[], fmi2Real dvUnknown[]) {
    Instance2 *inst = enter(c, PHASE_INITIALIZATION | RUNNING | PHASE_STEP_FAILED | PHASE_TERMINATED | PHASE_ERROR,
                            "fmi2GetDirectionalDerivative");
    if (!inst) return fmi2Error;
    return to_fmi2(core_directional_derivative(&inst->core, vUnknown_ref, nUnknown, vKnown_ref, nKnown, dvKnown,
                                               dvUnknown));
}

/* ---- Co-Simulation ------------------------------------------------------ */

static Instance2 *enter_cs(fmi2Component c, int allowed, const char *function) {
    Instance2 *inst = enter(c, allowed, function);
    if (inst && inst->type != fmi2CoSimulation) {
        core_log(&inst->core, CORE_ERROR, "logStatusError", "%s: only for Co-Simulation instances", function);
        return NULL;
    }
    return inst;
}

fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                       const fmi2Integer order[], const fmi2Real value[]) {
    Instance2 *inst = enter_cs(c, BEFORE_INIT_END | PHASE_STEP, "fmi2SetRealInputDerivatives");
    (void)vr; (void)order; (void)value;
    if (!inst) return fmi2Error;
    core_log(&inst->core, CORE_ERROR, "logStatusError",
             "fmi2SetRealInputDerivatives: not supported (canInterpolateInputs = false)");
    return nvr == 0 ? fmi2OK : fmi2Error;
}

fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                        const fmi2Integer order[], fmi2Real value[]) {
    Instance2 *inst = enter_cs(c, PHASE_STEP | PHASE_STEP_FAILED | PHASE_TERMINATED, "fmi2GetRealOutputDerivatives");
    (void)vr; (void)order; (void)value;
    if (!inst) return fmi2Error;
    core_log(&inst->core, CORE_ERROR, "logStatusError",
             "fmi2GetRealOutputDerivatives: not supported (maxOutputDerivativeOrder = 0)");
    return nvr == 0 ? fmi2OK : fmi2Error;
}

fmi2Status fmi2DoStep(fmi2Component c, fmi2Real currentCommunicationPoint, fmi2Real communicationStepSize,
                      fmi2Boolean noSetFMUStatePriorToCurrentPoint) {
    Instance2 *inst = enter_cs(c, PHASE_STEP, "fmi2DoStep");
    CoreStatus s;
    (void)noSetFMUStatePriorToCurrentPoint;
    if (!inst) return fmi2Error;
    /* A refused step (bad arguments, too much work) changes nothing. */
    s = core_check_step(&inst->core, currentCommunicationPoint, communicationStepSize, "fmi2DoStep");
    if (s != CORE_OK) return to_fmi2(s);
    s = core_do_step(&inst->core, currentCommunicationPoint, communicationStepSize);
    if (s >= CORE_ERROR) inst->core.s.phase = PHASE_STEP_FAILED; /* the integration itself failed */
    return to_fmi2(s);
}

fmi2Status fmi2CancelStep(fmi2Component c) {
    Instance2 *inst = enter_cs(c, PHASE_STEP, "fmi2CancelStep");
    if (!inst) return fmi2Error;
    core_log(&inst->core, CORE_ERROR, "logStatusError", "fmi2CancelStep: doStep is synchronous; nothing to cancel");
    return fmi2Error;
}

static fmi2Status cs_status(fmi2Component c, const char *function, void *value) {
    Instance2 *inst = enter_cs(c, PHASE_STEP | PHASE_STEP_FAILED | PHASE_TERMINATED, function);
    if (!inst) return fmi2Error;
    if (!value) {
        core_log(&inst->core, CORE_ERROR, "logStatusError", "%s: null pointer", function);
        return fmi2Error;
    }
    return fmi2Discard;
}

fmi2Status fmi2GetStatus(fmi2Component c, const fmi2StatusKind s, fmi2Status *value) {
    (void)s;
    return cs_status(c, "fmi2GetStatus", value);
}
fmi2Status fmi2GetRealStatus(fmi2Component c, const fmi2StatusKind s, fmi2Real *value) {
    Instance2 *inst = (Instance2 *)c;
    fmi2Status st = cs_status(c, "fmi2GetRealStatus", value);
    if (st == fmi2Discard && s == fmi2LastSuccessfulTime) {
        *value = inst->core.s.time;
        return fmi2OK;
    }
    return st;
}
fmi2Status fmi2GetIntegerStatus(fmi2Component c, const fmi2StatusKind s, fmi2Integer *value) {
    (void)s;
    return cs_status(c, "fmi2GetIntegerStatus", value);
}
fmi2Status fmi2GetBooleanStatus(fmi2Component c, const fmi2StatusKind s, fmi2Boolean *value) {
    Instance2 *inst = (Instance2 *)c;
    fmi2Status st = cs_status(c, "fmi2GetBooleanStatus", value);
    if (st == fmi2Discard && s == fmi2Terminated) {
        *value = inst->core.s.phase == PHASE_TERMINATED ? fmi2True : fmi2False;
        return fmi2OK;
    }
    return st;
}
fmi2Status fmi2GetStringStatus(fmi2Component c, const fmi2StatusKind s, fmi2String *value) {
    (void)s;
    return cs_status(c, "fmi2GetStringStatus", value);
}

/* ---- Model Exchange ------------------------------------------------------ */

static Instance2 *enter_me(fmi2Component c, int allowed, const char *function) {
    Instance2 *inst = enter(c, allowed, function);
    if (inst && inst->type != fmi2ModelExchange) {
        core_log(&inst->core, CORE_ERROR, "logStatusError", "%s: only for Model Exchange instances", function);
        return NULL;
    }
    return inst;
}

fmi2Status fmi2EnterEventMode(fmi2Component c) {
    Instance2 *inst = enter_me(c, PHASE_EVENT | PHASE_CONTINUOUS, "fmi2EnterEventMode");
    if (!inst) return fmi2Error;
    inst->core.s.phase = PHASE_EVENT;
    return fmi2OK;
}

fmi2Status fmi2NewDiscreteStates(fmi2Component c, fmi2EventInfo *info) {
    Instance2 *inst = enter_me(c, PHASE_EVENT, "fmi2NewDiscreteStates");
    if (!inst) return fmi2Error;
    if (!info) {
        core_log(&inst->core, CORE_ERROR, "logStatusError", "fmi2NewDiscreteStates: null pointer");
        return fmi2Error;
    }
    info->newDiscreteStatesNeeded = fmi2False;
    info->terminateSimulation = fmi2False;
    info->nominalsOfContinuousStatesChanged = fmi2False;
    info->valuesOfContinuousStatesChanged = fmi2False;
    info->nextEventTimeDefined = fmi2False;
    info->nextEventTime = 0.0;
    return fmi2OK;
}

fmi2Status fmi2EnterContinuousTimeMode(fmi2Component c) {
    Instance2 *inst = enter_me(c, PHASE_EVENT, "fmi2EnterContinuousTimeMode");
    if (!inst) return fmi2Error;
    inst->core.s.phase = PHASE_CONTINUOUS;
    return fmi2OK;
}

fmi2Status fmi2CompletedIntegratorStep(fmi2Component c, fmi2Boolean noSetFMUStatePriorToCurrentPoint,
                                       fmi2Boolean *enterEventMode, fmi2Boolean *terminateSimulation) {
    Instance2 *inst = enter_me(c, PHASE_CONTINUOUS, "fmi2CompletedIntegratorStep");
    (void)noSetFMUStatePriorToCurrentPoint;
    if (!inst) return fmi2Error;
    if (!enterEventMode || !terminateSimulation) {
        core_log(&inst->core, CORE_ERROR, "logStatusError", "fmi2CompletedIntegratorStep: null pointer");
        return fmi2Error;
    }
    *enterEventMode = fmi2False;
    *terminateSimulation = fmi2False;
    return fmi2OK;
}

fmi2Status fmi2SetTime(fmi2Component c, fmi2Real time) {
    Instance2 *inst = enter_me(c, PHASE_EVENT | PHASE_CONTINUOUS, "fmi2SetTime");
    if (!inst) return fmi2Error;
    if (!isfinite(time)) {
        core_log(&inst->core, CORE_ERROR, "logStatusError", "fmi2SetTime: expected a finite time, got %g", time);
        return fmi2Error;
    }
    inst->core.s.time = time;
    core_invalidate(&inst->core);
    return fmi2OK;
}

fmi2Status fmi2SetContinuousStates(fmi2Component c, const fmi2Real x[], size_t nx) {
    Instance2 *inst = enter_me(c, PHASE_CONTINUOUS, "fmi2SetContinuousStates");
    if (!inst) return fmi2Error;
    return to_fmi2(core_set_states(&inst->core, x, nx));
}

fmi2Status fmi2GetDerivatives(fmi2Component c, fmi2Real derivatives[], size_t nx) {
    Instance2 *inst = enter_me(c, PHASE_EVENT | PHASE_CONTINUOUS | PHASE_TERMINATED | PHASE_ERROR,
                               "fmi2GetDerivatives");
    if (!inst) return fmi2Error;
    if (!derivatives || nx != MODEL_NX) {
        core_log(&inst->core, CORE_ERROR, "logStatusError", "fmi2GetDerivatives: expected %d values and a buffer",
                 MODEL_NX);
        return fmi2Error;
    }
    if (core_derivatives(&inst->core) != CORE_OK) return fmi2Error;
    memcpy(derivatives, inst->core.xdot, sizeof inst->core.xdot);
    return fmi2OK;
}

fmi2Status fmi2GetEventIndicators(fmi2Component c, fmi2Real eventIndicators[], size_t ni) {
    Instance2 *inst = enter_me(c, PHASE_INITIALIZATION | PHASE_EVENT | PHASE_CONTINUOUS | PHASE_TERMINATED |
                                      PHASE_ERROR, "fmi2GetEventIndicators");
    (void)eventIndicators;
    if (!inst) return fmi2Error;
    if (ni != 0) {
        core_log(&inst->core, CORE_ERROR, "logStatusError", "fmi2GetEventIndicators: expected 0 indicators, got %zu",
                 ni);
        return fmi2Error;
    }
    return fmi2OK;
}

fmi2Status fmi2GetContinuousStates(fmi2Component c, fmi2Real x[], size_t nx) {
    Instance2 *inst = enter_me(c, PHASE_INITIALIZATION | PHASE_EVENT | PHASE_CONTINUOUS | PHASE_TERMINATED |
                                      PHASE_ERROR, "fmi2GetContinuousStates");
    if (!inst) return fmi2Error;
    if (!x || nx != MODEL_NX) {
        core_log(&inst->core, CORE_ERROR, "logStatusError", "fmi2GetContinuousStates: expected %d values and a buffer",
                 MODEL_NX);
        return fmi2Error;
    }
    memcpy(x, inst->core.s.x, sizeof inst->core.s.x);
    return fmi2OK;
}

fmi2Status fmi2GetNominalsOfContinuousStates(fmi2Component c, fmi2Real x_nominal[], size_t nx) {
    Instance2 *inst = enter_me(c, PHASE_INSTANTIATED | PHASE_EVENT | PHASE_CONTINUOUS | PHASE_TERMINATED | PHASE_ERROR,
                               "fmi2GetNominalsOfContinuousStates");
    if (!inst) return fmi2Error;
    if (!x_nominal || nx != MODEL_NX) {
        core_log(&inst->core, CORE_ERROR, "logStatusError",
                 "fmi2GetNominalsOfContinuousStates: expected %d values and a buffer", MODEL_NX);
        return fmi2Error;
    }
    for (size_t i = 0; i < nx; i++) x_nominal[i] = 1.0;
    return fmi2OK;
}
