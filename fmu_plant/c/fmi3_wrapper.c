/* Generic FMI 3.0 wrapper (Model Exchange and Co-Simulation) around core.c.
 * Never edited per model. Every entry point checks its instance pointer, its
 * call sequence (phase masks below), value references, array sizes, null
 * pointers and non-finite values, and answers fmi3Error with a log message
 * instead of crashing.
 *
 * FMI 3 needs an independent variable: "time" has the value reference
 * MODEL_NVARS (the first one after the variable table), is read with
 * fmi3GetFloat64 and is never set through fmi3SetFloat64 (fmi3SetTime in
 * Model Exchange, fmi3DoStep in Co-Simulation). Only Float64 variables exist;
 * the other typed getters and setters accept empty requests only.
 */
#include <math.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi3Functions.h"
#include "core.h"

#define VR_TIME ((fmi3ValueReference)MODEL_NVARS)

typedef enum { TYPE_MODEL_EXCHANGE = 0, TYPE_CO_SIMULATION = 1 } InstanceType;

typedef struct {
    Core core; /* first member: plain data + caches */
    InstanceType type;
    int event_mode_used; /* CS only: the importer uses Event Mode */
    fmi3InstanceEnvironment env;
    fmi3LogMessageCallback log_message; /* may be NULL in FMI 3 */
} Instance3;

#define ALL_PHASES 0xff
#define BEFORE_INIT_END (PHASE_INSTANTIATED | PHASE_INITIALIZATION)
#define RUNNING (PHASE_STEP | PHASE_EVENT | PHASE_CONTINUOUS)
#define GET_ALLOWED (BEFORE_INIT_END | RUNNING | PHASE_TERMINATED | PHASE_STEP_FAILED | PHASE_ERROR)
#define SET_ALLOWED (BEFORE_INIT_END | RUNNING)
#define ME_EVAL_ALLOWED (PHASE_INITIALIZATION | PHASE_EVENT | PHASE_CONTINUOUS | PHASE_TERMINATED | PHASE_ERROR)

static fmi3Status to_fmi3(CoreStatus s) {
    switch (s) {
    case CORE_OK: return fmi3OK;
    case CORE_WARNING: return fmi3Warning;
    case CORE_DISCARD: return fmi3Discard;
    case CORE_ERROR: return fmi3Error;
    default: return fmi3Fatal;
    }
}

static void logger3(void *env, int status, const char *category, const char *message) {
    Instance3 *inst = (Instance3 *)env;
    if (inst->log_message) inst->log_message(inst->env, (fmi3Status)status, category, message);
}

/* Logging before an instance exists. */
static void log_early(fmi3LogMessageCallback log_message, fmi3InstanceEnvironment env, const char *fmt, ...) {
    char message[1024];
    va_list ap;
    if (!log_message) return;
    va_start(ap, fmt);
    vsnprintf(message, sizeof message, fmt, ap);
    va_end(ap);
    log_message(env, fmi3Error, "logStatusError", message);
}

static Instance3 *valid_instance(fmi3Instance instance) {
    Instance3 *inst = (Instance3 *)instance;
    if (!inst || inst->core.s.magic != STATE_MAGIC) return NULL;
    return inst;
}

/* Checks the instance and the call sequence; on failure logs and returns NULL. */
static Instance3 *enter(fmi3Instance instance, int allowed, const char *function) {
    Instance3 *inst = valid_instance(instance);
    if (!inst) return NULL;
    if (!core_phase_allowed(&inst->core, allowed, function)) return NULL;
    return inst;
}

static Instance3 *enter_type(fmi3Instance instance, InstanceType type, int allowed, const char *function) {
    Instance3 *inst = valid_instance(instance);
    if (!inst) return NULL;
    if (inst->type != type) {
        core_log(&inst->core, CORE_ERROR, "logStatusError", "%s: only for %s instances", function,
                 type == TYPE_CO_SIMULATION ? "Co-Simulation" : "Model Exchange");
        return NULL;
    }
    if (!core_phase_allowed(&inst->core, allowed, function)) return NULL;
    return inst;
}

#define enter_cs(i, allowed, f) enter_type((i), TYPE_CO_SIMULATION, (allowed), (f))
#define enter_me(i, allowed, f) enter_type((i), TYPE_MODEL_EXCHANGE, (allowed), (f))

static fmi3Status error(Instance3 *inst, const char *fmt, ...) {
    char message[1024];
    va_list ap;
    va_start(ap, fmt);
    vsnprintf(message, sizeof message, fmt, ap);
    va_end(ap);
    core_log(&inst->core, CORE_ERROR, "logStatusError", "%s", message);
    return fmi3Error;
}

/* ---- Inquire version, logging ------------------------------------------- */

const char *fmi3GetVersion(void) { return fmi3Version; }

fmi3Status fmi3SetDebugLogging(fmi3Instance instance, fmi3Boolean loggingOn, size_t nCategories,
                               const fmi3String categories[]) {
    Instance3 *inst = enter(instance, ALL_PHASES, "fmi3SetDebugLogging");
    if (!inst) return fmi3Error;
    if (nCategories > 0 && !categories) return error(inst, "fmi3SetDebugLogging: null categories");
    for (size_t i = 0; i < nCategories; i++) {
        if (!categories[i] ||
            (strcmp(categories[i], "logStatusError") != 0 && strcmp(categories[i], "logStatusFatal") != 0))
            return error(inst, "fmi3SetDebugLogging: unknown log category %s (expected logStatusError or logStatusFatal)",
                         categories[i] ? categories[i] : "(null)");
    }
    inst->core.logging_on = loggingOn ? 1 : 0;
    return fmi3OK;
}

/* ---- Creation and destruction ------------------------------------------- */

static Instance3 *instantiate(const char *function, InstanceType type, fmi3String instanceName,
                              fmi3String instantiationToken, fmi3Boolean loggingOn,
                              fmi3InstanceEnvironment env, fmi3LogMessageCallback log_message) {
    Instance3 *inst;
    if (!instanceName || !instanceName[0]) {
        log_early(log_message, env, "%s: expected a non-empty instance name", function);
        return NULL;
    }
#ifdef CORE_CO_SIMULATION_ONLY
    if (type != TYPE_CO_SIMULATION) {
        log_early(log_message, env, "%s: this FMU is Co-Simulation only (a discrete-time block)", function);
        return NULL;
    }
#endif
    if (!instantiationToken || strcmp(instantiationToken, MODEL_GUID) != 0) {
        log_early(log_message, env, "%s: expected instantiation token %s, got %s", function, MODEL_GUID,
                  instantiationToken ? instantiationToken : "(null)");
        return NULL;
    }
    inst = (Instance3 *)calloc(1, sizeof *inst);
    if (!inst) {
        log_early(log_message, env, "%s: out of memory", function);
        return NULL;
    }
    inst->type = type;
    inst->env = env;
    inst->log_message = log_message;
    core_reset(&inst->core, instanceName, logger3, inst, loggingOn ? 1 : 0);
    return inst;
}

fmi3Instance fmi3InstantiateModelExchange(fmi3String instanceName, fmi3String instantiationToken,
                                          fmi3String resourcePath, fmi3Boolean visible, fmi3Boolean loggingOn,
                                          fmi3InstanceEnvironment instanceEnvironment,
                                          fmi3LogMessageCallback logMessage) {
    (void)resourcePath;
    (void)visible;
    return instantiate("fmi3InstantiateModelExchange", TYPE_MODEL_EXCHANGE, instanceName, instantiationToken,
                       loggingOn, instanceEnvironment, logMessage);
}

fmi3Instance fmi3InstantiateCoSimulation(fmi3String instanceName, fmi3String instantiationToken,
                                         fmi3String resourcePath, fmi3Boolean visible, fmi3Boolean loggingOn,
                                         fmi3Boolean eventModeUsed, fmi3Boolean earlyReturnAllowed,
                                         const fmi3ValueReference requiredIntermediateVariables[],
                                         size_t nRequiredIntermediateVariables,
                                         fmi3InstanceEnvironment instanceEnvironment,
                                         fmi3LogMessageCallback logMessage,
                                         fmi3IntermediateUpdateCallback intermediateUpdate) {
    Instance3 *inst;
    (void)resourcePath;
    (void)visible;
    (void)earlyReturnAllowed; /* doStep never returns early */
    (void)requiredIntermediateVariables;
    (void)intermediateUpdate; /* providesIntermediateUpdate = false: never called */
    if (nRequiredIntermediateVariables > 0) {
        log_early(logMessage, instanceEnvironment,
                  "fmi3InstantiateCoSimulation: expected no required intermediate variables "
                  "(providesIntermediateUpdate = false), got %zu", nRequiredIntermediateVariables);
        return NULL;
    }
    inst = instantiate("fmi3InstantiateCoSimulation", TYPE_CO_SIMULATION, instanceName, instantiationToken,
                       loggingOn, instanceEnvironment, logMessage);
    /* hasEventMode = false, but an importer that uses Event Mode anyway gets a
     * consistent (event-free) Event Mode rather than undefined behaviour. */
    if (inst) inst->event_mode_used = eventModeUsed ? 1 : 0;
    return inst;
}

fmi3Instance fmi3InstantiateScheduledExecution(fmi3String instanceName, fmi3String instantiationToken,
                                               fmi3String resourcePath, fmi3Boolean visible,
                                               fmi3Boolean loggingOn, fmi3InstanceEnvironment instanceEnvironment,
                                               fmi3LogMessageCallback logMessage,
                                               fmi3ClockUpdateCallback clockUpdate,
                                               fmi3LockPreemptionCallback lockPreemption,
                                               fmi3UnlockPreemptionCallback unlockPreemption) {
    (void)instanceName; (void)instantiationToken; (void)resourcePath; (void)visible; (void)loggingOn;
    (void)clockUpdate; (void)lockPreemption; (void)unlockPreemption;
    log_early(logMessage, instanceEnvironment,
              "fmi3InstantiateScheduledExecution: this FMU supports Model Exchange and Co-Simulation only");
    return NULL;
}

void fmi3FreeInstance(fmi3Instance instance) {
    Instance3 *inst = valid_instance(instance);
    if (!inst) return;
    core_free_states(&inst->core); /* the states the importer did not free */
    inst->core.s.magic = 0;
    free(inst);
}

/* ---- Initialization, termination, reset --------------------------------- */

fmi3Status fmi3EnterInitializationMode(fmi3Instance instance, fmi3Boolean toleranceDefined, fmi3Float64 tolerance,
                                       fmi3Float64 startTime, fmi3Boolean stopTimeDefined, fmi3Float64 stopTime) {
    Instance3 *inst = enter(instance, PHASE_INSTANTIATED, "fmi3EnterInitializationMode");
    (void)toleranceDefined;
    (void)tolerance;
    if (!inst) return fmi3Error;
    if (!isfinite(startTime) || (stopTimeDefined && !(stopTime >= startTime)))
        return error(inst, "fmi3EnterInitializationMode: expected finite startTime <= stopTime, got %g, %g",
                     startTime, stopTime);
    inst->core.s.time = startTime;
    inst->core.s.phase = PHASE_INITIALIZATION;
    return to_fmi3(core_initialize(&inst->core));
}

fmi3Status fmi3ExitInitializationMode(fmi3Instance instance) {
    Instance3 *inst = enter(instance, PHASE_INITIALIZATION, "fmi3ExitInitializationMode");
    CoreStatus s;
    if (!inst) return fmi3Error;
    s = core_initialize(&inst->core); /* parameters may have changed in initialization mode */
    if (s != CORE_OK) {
        if (s >= CORE_ERROR) inst->core.s.phase = PHASE_ERROR;
        return to_fmi3(s);
    }
    if (inst->type == TYPE_CO_SIMULATION && !inst->event_mode_used)
        inst->core.s.phase = PHASE_STEP;
    else
        inst->core.s.phase = PHASE_EVENT;
    return fmi3OK;
}

fmi3Status fmi3EnterEventMode(fmi3Instance instance) {
    Instance3 *inst = valid_instance(instance);
    if (!inst) return fmi3Error;
    if (inst->type == TYPE_CO_SIMULATION && !inst->event_mode_used)
        return error(inst, "fmi3EnterEventMode: Event Mode is not used by this Co-Simulation instance "
                           "(hasEventMode = false, eventModeUsed = false)");
    if (!enter(instance, inst->type == TYPE_CO_SIMULATION ? (PHASE_STEP | PHASE_EVENT) : (PHASE_EVENT | PHASE_CONTINUOUS),
               "fmi3EnterEventMode"))
        return fmi3Error;
    inst->core.s.phase = PHASE_EVENT;
    return fmi3OK;
}

fmi3Status fmi3Terminate(fmi3Instance instance) {
    Instance3 *inst = enter(instance, RUNNING | PHASE_STEP_FAILED, "fmi3Terminate");
    if (!inst) return fmi3Error;
    inst->core.s.phase = PHASE_TERMINATED;
    return fmi3OK;
}

fmi3Status fmi3Reset(fmi3Instance instance) {
    Instance3 *inst = enter(instance, ALL_PHASES, "fmi3Reset");
    if (!inst) return fmi3Error;
    core_restart(&inst->core);
    return fmi3OK;
}

/* ---- Float64 variables --------------------------------------------------- */

/* Checks sizes, pointers and value references (time included) of a Float64 access. */
static CoreStatus check_float64(Instance3 *inst, const fmi3ValueReference vr[], size_t nvr, const void *values,
                                size_t nValues, const char *function) {
    if (nValues != nvr) {
        core_log(&inst->core, CORE_ERROR, "logStatusError",
                 "%s: expected nValues = nValueReferences = %zu (all variables are scalars), got %zu", function, nvr,
                 nValues);
        return CORE_ERROR;
    }
    if (nvr == 0) return CORE_OK;
    if (!vr || !values) {
        core_log(&inst->core, CORE_ERROR, "logStatusError", "%s: null pointer for %zu value references", function, nvr);
        return CORE_ERROR;
    }
    for (size_t i = 0; i < nvr; i++) {
        if (vr[i] == VR_TIME) continue;
        if (core_check_vrs(&inst->core, &vr[i], 1, values, function) != CORE_OK) return CORE_ERROR;
    }
    return CORE_OK;
}

fmi3Status fmi3GetFloat64(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,
                          fmi3Float64 values[], size_t nValues) {
    Instance3 *inst = enter(instance, GET_ALLOWED, "fmi3GetFloat64");
    CoreStatus s;
    if (!inst) return fmi3Error;
    s = check_float64(inst, valueReferences, nValueReferences, values, nValues, "fmi3GetFloat64");
    if (s != CORE_OK) return to_fmi3(s);
    for (size_t i = 0; i < nValueReferences; i++) {
        if (valueReferences[i] == VR_TIME) {
            values[i] = inst->core.s.time;
            continue;
        }
        s = core_get_real(&inst->core, valueReferences[i], &values[i]);
        if (s != CORE_OK) return to_fmi3(s);
    }
    return fmi3OK;
}

fmi3Status fmi3SetFloat64(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,
                          const fmi3Float64 values[], size_t nValues) {
    Instance3 *inst = enter(instance, SET_ALLOWED, "fmi3SetFloat64");
    CoreStatus s;
    if (!inst) return fmi3Error;
    s = check_float64(inst, valueReferences, nValueReferences, values, nValues, "fmi3SetFloat64");
    if (s != CORE_OK) return to_fmi3(s);
    for (size_t i = 0; i < nValueReferences; i++) {
        fmi3ValueReference vr = valueReferences[i];
        if (vr == VR_TIME)
            return error(inst, "fmi3SetFloat64: time (value reference %u) is the independent variable and cannot be "
                               "set (use fmi3SetTime in Model Exchange, fmi3DoStep in Co-Simulation)", vr);
        if (MODEL_VARS[vr].kind == KIND_PARAMETER && MODEL_VARS[vr].variability == VAR_TUNABLE &&
            (inst->core.s.phase & PHASE_CONTINUOUS))
            return error(inst, "fmi3SetFloat64: tunable parameter %s can only change in Event Mode",
                         MODEL_VAR_NAMES[vr]);
        s = core_set_real(&inst->core, vr, values[i]);
        if (s != CORE_OK) return to_fmi3(s);
    }
    return fmi3OK;
}

/* ---- Variables of the other types (this FMU has none) -------------------- */

static fmi3Status no_variables(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr, const void *values,
                               const char *function, int allowed) {
    Instance3 *inst = enter(instance, allowed, function);
    if (!inst) return fmi3Error;
    if (nvr == 0) return fmi3OK;
    if (!vr || !values) return error(inst, "%s: null pointer for %zu value references", function, nvr);
    return error(inst, "%s: unknown value reference %u (this FMU has only Float64 variables)", function, vr[0]);
}

#define GETTER(NAME, TYPE)                                                                                         \
    fmi3Status NAME(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,  \
                    TYPE values[], size_t nValues) {                                                             \
        (void)nValues;                                                                                           \
        return no_variables(instance, valueReferences, nValueReferences, values, #NAME, GET_ALLOWED);            \
    }
#define SETTER(NAME, TYPE)                                                                                         \
    fmi3Status NAME(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,  \
                    const TYPE values[], size_t nValues) {                                                       \
        (void)nValues;                                                                                           \
        return no_variables(instance, valueReferences, nValueReferences, values, #NAME, SET_ALLOWED);            \
    }

GETTER(fmi3GetFloat32, fmi3Float32)
GETTER(fmi3GetInt8, fmi3Int8)
GETTER(fmi3GetUInt8, fmi3UInt8)
GETTER(fmi3GetInt16, fmi3Int16)
GETTER(fmi3GetUInt16, fmi3UInt16)
GETTER(fmi3GetInt32, fmi3Int32)
GETTER(fmi3GetUInt32, fmi3UInt32)
GETTER(fmi3GetInt64, fmi3Int64)
GETTER(fmi3GetUInt64, fmi3UInt64)
GETTER(fmi3GetBoolean, fmi3Boolean)
GETTER(fmi3GetString, fmi3String)
SETTER(fmi3SetFloat32, fmi3Float32)
SETTER(fmi3SetInt8, fmi3Int8)
SETTER(fmi3SetUInt8, fmi3UInt8)
SETTER(fmi3SetInt16, fmi3Int16)
SETTER(fmi3SetUInt16, fmi3UInt16)
SETTER(fmi3SetInt32, fmi3Int32)
SETTER(fmi3SetUInt32, fmi3UInt32)
SETTER(fmi3SetInt64, fmi3Int64)
SETTER(fmi3SetUInt64, fmi3UInt64)
SETTER(fmi3SetBoolean, fmi3Boolean)
SETTER(fmi3SetString, fmi3String)

fmi3Status fmi3GetBinary(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,
                         size_t valueSizes[], fmi3Binary values[], size_t nValues) {
    (void)nValues;
    if (nValueReferences > 0 && !valueSizes) {
        Instance3 *inst = enter(instance, GET_ALLOWED, "fmi3GetBinary");
        return inst ? error(inst, "fmi3GetBinary: null valueSizes") : fmi3Error;
    }
    return no_variables(instance, valueReferences, nValueReferences, values, "fmi3GetBinary", GET_ALLOWED);
}

fmi3Status fmi3SetBinary(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,
                         const size_t valueSizes[], const fmi3Binary values[], size_t nValues) {
    (void)nValues;
    if (nValueReferences > 0 && !valueSizes) {
        Instance3 *inst = enter(instance, SET_ALLOWED, "fmi3SetBinary");
        return inst ? error(inst, "fmi3SetBinary: null valueSizes") : fmi3Error;
    }
    return no_variables(instance, valueReferences, nValueReferences, values, "fmi3SetBinary", SET_ALLOWED);
}

/* ---- Clocks (this FMU has none) ------------------------------------------ */

static fmi3Status no_clocks(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr, const void *values,
                            const char *function) {
    Instance3 *inst = enter(instance, ALL_PHASES, function);
    if (!inst) return fmi3Error;
    if (nvr == 0) return fmi3OK;
    if (!vr || !values) return error(inst, "%s: null pointer for %zu value references", function, nvr);
    return error(inst, "%s: unknown clock value reference %u (this FMU has no clocks)", function, vr[0]);
}

fmi3Status fmi3GetClock(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,
                        fmi3Clock values[]) {
    return no_clocks(instance, valueReferences, nValueReferences, values, "fmi3GetClock");
}
fmi3Status fmi3SetClock(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,
                        const fmi3Clock values[]) {
    return no_clocks(instance, valueReferences, nValueReferences, values, "fmi3SetClock");
}
fmi3Status fmi3GetIntervalDecimal(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                                  size_t nValueReferences, fmi3Float64 intervals[],
                                  fmi3IntervalQualifier qualifiers[]) {
    (void)qualifiers;
    return no_clocks(instance, valueReferences, nValueReferences, intervals, "fmi3GetIntervalDecimal");
}
fmi3Status fmi3GetIntervalFraction(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                                   size_t nValueReferences, fmi3UInt64 counters[], fmi3UInt64 resolutions[],
                                   fmi3IntervalQualifier qualifiers[]) {
    (void)resolutions;
    (void)qualifiers;
    return no_clocks(instance, valueReferences, nValueReferences, counters, "fmi3GetIntervalFraction");
}
fmi3Status fmi3GetShiftDecimal(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                               size_t nValueReferences, fmi3Float64 shifts[]) {
    return no_clocks(instance, valueReferences, nValueReferences, shifts, "fmi3GetShiftDecimal");
}
fmi3Status fmi3GetShiftFraction(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                                size_t nValueReferences, fmi3UInt64 counters[], fmi3UInt64 resolutions[]) {
    (void)resolutions;
    return no_clocks(instance, valueReferences, nValueReferences, counters, "fmi3GetShiftFraction");
}
fmi3Status fmi3SetIntervalDecimal(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                                  size_t nValueReferences, const fmi3Float64 intervals[]) {
    return no_clocks(instance, valueReferences, nValueReferences, intervals, "fmi3SetIntervalDecimal");
}
fmi3Status fmi3SetIntervalFraction(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                                   size_t nValueReferences, const fmi3UInt64 counters[],
                                   const fmi3UInt64 resolutions[]) {
    (void)resolutions;
    return no_clocks(instance, valueReferences, nValueReferences, counters, "fmi3SetIntervalFraction");
}
fmi3Status fmi3SetShiftDecimal(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                               size_t nValueReferences, const fmi3Float64 shifts[]) {
    return no_clocks(instance, valueReferences, nValueReferences, shifts, "fmi3SetShiftDecimal");
}
fmi3Status fmi3SetShiftFraction(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                                size_t nValueReferences, const fmi3UInt64 counters[],
                                const fmi3UInt64 resolutions[]) {
    (void)resolutions;
    return no_clocks(instance, valueReferences, nValueReferences, counters, "fmi3SetShiftFraction");
}

fmi3Status fmi3ActivateModelPartition(fmi3Instance instance, fmi3ValueReference clockReference,
                                      fmi3Float64 activationTime) {
    Instance3 *inst = valid_instance(instance);
    (void)activationTime;
    if (!inst) return fmi3Error;
    return error(inst, "fmi3ActivateModelPartition: only for Scheduled Execution (unknown clock %u)", clockReference);
}

/* ---- Variable dependencies ------------------------------------------------ */

fmi3Status fmi3GetNumberOfVariableDependencies(fmi3Instance instance, fmi3ValueReference valueReference,
                                               size_t *nDependencies) {
    Instance3 *inst = enter(instance, ALL_PHASES, "fmi3GetNumberOfVariableDependencies");
    (void)valueReference;
    if (!inst) return fmi3Error;
    if (!nDependencies) return error(inst, "fmi3GetNumberOfVariableDependencies: null pointer");
    return error(inst, "fmi3GetNumberOfVariableDependencies: not supported (providesPerElementDependencies = false; "
                       "the dependencies are in the ModelStructure of modelDescription.xml)");
}

fmi3Status fmi3GetVariableDependencies(fmi3Instance instance, fmi3ValueReference dependent,
                                       size_t elementIndicesOfDependent[], fmi3ValueReference independents[],
                                       size_t elementIndicesOfIndependents[], fmi3DependencyKind dependencyKinds[],
                                       size_t nDependencies) {
    Instance3 *inst = enter(instance, ALL_PHASES, "fmi3GetVariableDependencies");
    (void)dependent; (void)elementIndicesOfDependent; (void)independents; (void)elementIndicesOfIndependents;
    (void)dependencyKinds; (void)nDependencies;
    if (!inst) return fmi3Error;
    return error(inst, "fmi3GetVariableDependencies: not supported (providesPerElementDependencies = false; "
                       "the dependencies are in the ModelStructure of modelDescription.xml)");
}

/* ---- FMU state ------------------------------------------------------------ */

/* Logs and returns 0 unless s is a complete state of this FMU (core_state_problem). */
static int check_state(Instance3 *inst, const CoreState *s, const char *function) {
    const char *problem = core_state_problem(s);
    if (problem) core_log(&inst->core, CORE_ERROR, "logStatusError", "%s: not a state of this FMU: %s", function, problem);
    return problem == NULL;
}

/* Whether a state's phase exists for this instance's interface type. */
static int state_fits(const Instance3 *inst, const CoreState *s) {
    if (inst->type == TYPE_MODEL_EXCHANGE) return !(s->phase & (PHASE_STEP | PHASE_STEP_FAILED));
    if (s->phase & PHASE_CONTINUOUS) return 0;
    return inst->event_mode_used || !(s->phase & PHASE_EVENT);
}

fmi3Status fmi3GetFMUState(fmi3Instance instance, fmi3FMUState *FMUState) {
    Instance3 *inst = enter(instance, ALL_PHASES, "fmi3GetFMUState"); /* in every state, FMI 3.0 */
    CoreState *copy;
    if (!inst) return fmi3Error;
    if (!FMUState) return error(inst, "fmi3GetFMUState: null pointer");
    if (*FMUState && !core_state_owned(&inst->core, *FMUState))
        return error(inst, "fmi3GetFMUState: *FMUState is neither NULL nor a state of this instance");
    copy = *FMUState ? (CoreState *)*FMUState : core_state_new(&inst->core);
    if (!copy) return error(inst, "fmi3GetFMUState: out of memory");
    *copy = inst->core.s;
    *FMUState = copy;
    return fmi3OK;
}

fmi3Status fmi3SetFMUState(fmi3Instance instance, fmi3FMUState FMUState) {
    /* Allowed after an error too: restoring a saved state is the way to go on. */
    Instance3 *inst = enter(instance, ALL_PHASES, "fmi3SetFMUState");
    const CoreState *s = (const CoreState *)FMUState;
    if (!inst) return fmi3Error;
    if (!check_state(inst, s, "fmi3SetFMUState")) return fmi3Error;
    if (!state_fits(inst, s))
        return error(inst, "fmi3SetFMUState: the state (phase %d) belongs to an instance of another interface type",
                     s->phase);
    inst->core.s = *s;
    core_invalidate(&inst->core);
    return fmi3OK;
}

fmi3Status fmi3FreeFMUState(fmi3Instance instance, fmi3FMUState *FMUState) {
    Instance3 *inst = enter(instance, ALL_PHASES, "fmi3FreeFMUState");
    if (!inst) return fmi3Error;
    if (!FMUState || !*FMUState) return fmi3OK;
    if (!core_state_free(&inst->core, *FMUState)) return error(inst, "fmi3FreeFMUState: not a state of this instance");
    *FMUState = NULL;
    return fmi3OK;
}

fmi3Status fmi3SerializedFMUStateSize(fmi3Instance instance, fmi3FMUState FMUState, size_t *size) {
    Instance3 *inst = enter(instance, ALL_PHASES, "fmi3SerializedFMUStateSize");
    if (!inst) return fmi3Error;
    if (!size) return error(inst, "fmi3SerializedFMUStateSize: null size pointer");
    if (!check_state(inst, (const CoreState *)FMUState, "fmi3SerializedFMUStateSize")) return fmi3Error;
    *size = sizeof(CoreState);
    return fmi3OK;
}

fmi3Status fmi3SerializeFMUState(fmi3Instance instance, fmi3FMUState FMUState, fmi3Byte serializedState[],
                                 size_t size) {
    Instance3 *inst = enter(instance, ALL_PHASES, "fmi3SerializeFMUState");
    if (!inst) return fmi3Error;
    if (!serializedState || size < sizeof(CoreState))
        return error(inst, "fmi3SerializeFMUState: expected a buffer of %zu bytes, got %zu", sizeof(CoreState), size);
    if (!check_state(inst, (const CoreState *)FMUState, "fmi3SerializeFMUState")) return fmi3Error;
    memcpy(serializedState, FMUState, sizeof(CoreState));
    return fmi3OK;
}

fmi3Status fmi3DeserializeFMUState(fmi3Instance instance, const fmi3Byte serializedState[], size_t size,
                                   fmi3FMUState *FMUState) {
    Instance3 *inst = enter(instance, ALL_PHASES, "fmi3DeserializeFMUState");
    CoreState tmp, *target;
    if (!inst) return fmi3Error;
    if (!serializedState || !FMUState || size != sizeof(CoreState))
        return error(inst, "fmi3DeserializeFMUState: expected %zu bytes and a state pointer, got %zu",
                     sizeof(CoreState), size);
    memcpy(&tmp, serializedState, sizeof tmp);
    if (!check_state(inst, &tmp, "fmi3DeserializeFMUState")) return fmi3Error;
    if (*FMUState && !core_state_owned(&inst->core, *FMUState))
        return error(inst, "fmi3DeserializeFMUState: *FMUState is neither NULL nor a state of this instance");
    target = *FMUState ? (CoreState *)*FMUState : core_state_new(&inst->core);
    if (!target) return error(inst, "fmi3DeserializeFMUState: out of memory");
    *target = tmp;
    *FMUState = target;
    return fmi3OK;
}

/* ---- Partial derivatives ---------------------------------------------------- */

#define DERIVATIVE_ALLOWED (PHASE_INITIALIZATION | RUNNING | PHASE_TERMINATED)

fmi3Status fmi3GetDirectionalDerivative(fmi3Instance instance, const fmi3ValueReference unknowns[], size_t nUnknowns,
                                        const fmi3ValueReference knowns[], size_t nKnowns, const fmi3Float64 seed[],
                                        size_t nSeed, fmi3Float64 sensitivity[], size_t nSensitivity) {
    Instance3 *inst = enter(instance, DERIVATIVE_ALLOWED, "fmi3GetDirectionalDerivative");
    if (!inst) return fmi3Error;
    if (nSeed != nKnowns || nSensitivity != nUnknowns)
        return error(inst, "fmi3GetDirectionalDerivative: expected nSeed = nKnowns (%zu) and nSensitivity = nUnknowns "
                           "(%zu), got %zu and %zu", nKnowns, nUnknowns, nSeed, nSensitivity);
    return to_fmi3(core_directional_derivative(&inst->core, unknowns, nUnknowns, knowns, nKnowns, seed, sensitivity));
}

/* sensitivity[j] = sum_i seed[i] d unknown_i / d known_j, one forward sweep per known. */
fmi3Status fmi3GetAdjointDerivative(fmi3Instance instance, const fmi3ValueReference unknowns[], size_t nUnknowns,
                                    const fmi3ValueReference knowns[], size_t nKnowns, const fmi3Float64 seed[],
                                    size_t nSeed, fmi3Float64 sensitivity[], size_t nSensitivity) {
    Instance3 *inst = enter(instance, DERIVATIVE_ALLOWED, "fmi3GetAdjointDerivative");
    static const double one = 1.0;
    double *column = NULL;
    CoreStatus s = CORE_OK;
    if (!inst) return fmi3Error;
    if (nSeed != nUnknowns || nSensitivity != nKnowns)
        return error(inst, "fmi3GetAdjointDerivative: expected nSeed = nUnknowns (%zu) and nSensitivity = nKnowns "
                           "(%zu), got %zu and %zu", nUnknowns, nKnowns, nSeed, nSensitivity);
    if ((nUnknowns && (!unknowns || !seed)) || (nKnowns && (!knowns || !sensitivity)))
        return error(inst, "fmi3GetAdjointDerivative: null pointer");
    if (nUnknowns && !core_finite(seed, nUnknowns)) return error(inst, "fmi3GetAdjointDerivative: seed is not finite");
    if (nUnknowns) {
        column = (double *)malloc(nUnknowns * sizeof(double));
        if (!column) return error(inst, "fmi3GetAdjointDerivative: out of memory");
    }
    for (size_t j = 0; j < nKnowns && s == CORE_OK; j++) {
        double sum = 0.0;
        s = core_directional_derivative(&inst->core, unknowns, nUnknowns, &knowns[j], 1, &one, column);
        for (size_t i = 0; s == CORE_OK && i < nUnknowns; i++) sum += seed[i] * column[i];
        sensitivity[j] = sum;
    }
    if (nKnowns == 0 && nUnknowns) /* still check the unknowns */
        s = core_directional_derivative(&inst->core, unknowns, nUnknowns, NULL, 0, NULL, column);
    free(column);
    return to_fmi3(s);
}

/* ---- Configuration mode (no structural parameters) --------------------------- */

fmi3Status fmi3EnterConfigurationMode(fmi3Instance instance) {
    Instance3 *inst = enter(instance, PHASE_INSTANTIATED | PHASE_STEP | PHASE_EVENT, "fmi3EnterConfigurationMode");
    if (!inst) return fmi3Error;
    return error(inst, "fmi3EnterConfigurationMode: this FMU has no structural parameters");
}

fmi3Status fmi3ExitConfigurationMode(fmi3Instance instance) {
    Instance3 *inst = valid_instance(instance);
    if (!inst) return fmi3Error;
    return error(inst, "fmi3ExitConfigurationMode: illegal call sequence (the FMU is never in Configuration Mode)");
}

/* ---- Discrete states (event-free model) ---------------------------------------- */

fmi3Status fmi3EvaluateDiscreteStates(fmi3Instance instance) {
    Instance3 *inst = valid_instance(instance);
    if (!inst) return fmi3Error;
    return error(inst, "fmi3EvaluateDiscreteStates: not supported (providesEvaluateDiscreteStates = false)");
}

fmi3Status fmi3UpdateDiscreteStates(fmi3Instance instance, fmi3Boolean *discreteStatesNeedUpdate,
                                    fmi3Boolean *terminateSimulation, fmi3Boolean *nominalsOfContinuousStatesChanged,
                                    fmi3Boolean *valuesOfContinuousStatesChanged, fmi3Boolean *nextEventTimeDefined,
                                    fmi3Float64 *nextEventTime) {
    Instance3 *inst = enter(instance, PHASE_EVENT, "fmi3UpdateDiscreteStates");
    if (!inst) return fmi3Error;
    if (!discreteStatesNeedUpdate || !terminateSimulation || !nominalsOfContinuousStatesChanged ||
        !valuesOfContinuousStatesChanged || !nextEventTimeDefined || !nextEventTime)
        return error(inst, "fmi3UpdateDiscreteStates: null pointer");
    *discreteStatesNeedUpdate = fmi3False;
    *terminateSimulation = fmi3False;
    *nominalsOfContinuousStatesChanged = fmi3False;
    *valuesOfContinuousStatesChanged = fmi3False;
    *nextEventTimeDefined = fmi3False;
    *nextEventTime = 0.0;
    return fmi3OK;
}

/* ---- Model Exchange ------------------------------------------------------------ */

fmi3Status fmi3EnterContinuousTimeMode(fmi3Instance instance) {
    Instance3 *inst = enter_me(instance, PHASE_EVENT, "fmi3EnterContinuousTimeMode");
    if (!inst) return fmi3Error;
    inst->core.s.phase = PHASE_CONTINUOUS;
    return fmi3OK;
}

fmi3Status fmi3CompletedIntegratorStep(fmi3Instance instance, fmi3Boolean noSetFMUStatePriorToCurrentPoint,
                                       fmi3Boolean *enterEventMode, fmi3Boolean *terminateSimulation) {
    Instance3 *inst = enter_me(instance, PHASE_CONTINUOUS, "fmi3CompletedIntegratorStep");
    (void)noSetFMUStatePriorToCurrentPoint;
    if (!inst) return fmi3Error;
    if (!enterEventMode || !terminateSimulation) return error(inst, "fmi3CompletedIntegratorStep: null pointer");
    *enterEventMode = fmi3False;
    *terminateSimulation = fmi3False;
    return fmi3OK;
}

fmi3Status fmi3SetTime(fmi3Instance instance, fmi3Float64 time) {
    Instance3 *inst = enter_me(instance, PHASE_EVENT | PHASE_CONTINUOUS, "fmi3SetTime");
    if (!inst) return fmi3Error;
    if (!isfinite(time)) return error(inst, "fmi3SetTime: expected a finite time, got %g", time);
    inst->core.s.time = time;
    core_invalidate(&inst->core);
    return fmi3OK;
}

fmi3Status fmi3SetContinuousStates(fmi3Instance instance, const fmi3Float64 continuousStates[],
                                   size_t nContinuousStates) {
    Instance3 *inst = enter_me(instance, PHASE_CONTINUOUS, "fmi3SetContinuousStates");
    if (!inst) return fmi3Error;
    return to_fmi3(core_set_states(&inst->core, continuousStates, nContinuousStates));
}

fmi3Status fmi3GetContinuousStateDerivatives(fmi3Instance instance, fmi3Float64 derivatives[],
                                             size_t nContinuousStates) {
    Instance3 *inst = enter_me(instance, ME_EVAL_ALLOWED, "fmi3GetContinuousStateDerivatives");
    if (!inst) return fmi3Error;
    if (!derivatives || nContinuousStates != MODEL_NX)
        return error(inst, "fmi3GetContinuousStateDerivatives: expected %d values and a buffer, got %zu", MODEL_NX,
                     nContinuousStates);
    if (core_derivatives(&inst->core) != CORE_OK) return fmi3Error;
    memcpy(derivatives, inst->core.xdot, sizeof inst->core.xdot);
    return fmi3OK;
}

fmi3Status fmi3GetEventIndicators(fmi3Instance instance, fmi3Float64 eventIndicators[], size_t nEventIndicators) {
    Instance3 *inst = enter_me(instance, ME_EVAL_ALLOWED, "fmi3GetEventIndicators");
    (void)eventIndicators;
    if (!inst) return fmi3Error;
    if (nEventIndicators != 0)
        return error(inst, "fmi3GetEventIndicators: expected 0 event indicators, got %zu", nEventIndicators);
    return fmi3OK;
}

fmi3Status fmi3GetContinuousStates(fmi3Instance instance, fmi3Float64 continuousStates[], size_t nContinuousStates) {
    Instance3 *inst = enter_me(instance, ME_EVAL_ALLOWED, "fmi3GetContinuousStates");
    if (!inst) return fmi3Error;
    if (!continuousStates || nContinuousStates != MODEL_NX)
        return error(inst, "fmi3GetContinuousStates: expected %d values and a buffer, got %zu", MODEL_NX,
                     nContinuousStates);
    memcpy(continuousStates, inst->core.s.x, sizeof inst->core.s.x);
    return fmi3OK;
}

fmi3Status fmi3GetNominalsOfContinuousStates(fmi3Instance instance, fmi3Float64 nominals[], size_t nContinuousStates) {
    Instance3 *inst = enter_me(instance, ME_EVAL_ALLOWED, "fmi3GetNominalsOfContinuousStates");
    if (!inst) return fmi3Error;
    if (!nominals || nContinuousStates != MODEL_NX)
        return error(inst, "fmi3GetNominalsOfContinuousStates: expected %d values and a buffer, got %zu", MODEL_NX,
                     nContinuousStates);
    for (size_t i = 0; i < nContinuousStates; i++) nominals[i] = 1.0;
    return fmi3OK;
}

fmi3Status fmi3GetNumberOfEventIndicators(fmi3Instance instance, size_t *nEventIndicators) {
    Instance3 *inst = enter_me(instance, ALL_PHASES, "fmi3GetNumberOfEventIndicators");
    if (!inst) return fmi3Error;
    if (!nEventIndicators) return error(inst, "fmi3GetNumberOfEventIndicators: null pointer");
    *nEventIndicators = 0;
    return fmi3OK;
}

fmi3Status fmi3GetNumberOfContinuousStates(fmi3Instance instance, size_t *nContinuousStates) {
    Instance3 *inst = enter_me(instance, ALL_PHASES, "fmi3GetNumberOfContinuousStates");
    if (!inst) return fmi3Error;
    if (!nContinuousStates) return error(inst, "fmi3GetNumberOfContinuousStates: null pointer");
    *nContinuousStates = MODEL_NX;
    return fmi3OK;
}

/* ---- Co-Simulation ------------------------------------------------------------- */

fmi3Status fmi3EnterStepMode(fmi3Instance instance) {
    Instance3 *inst = enter_cs(instance, PHASE_EVENT, "fmi3EnterStepMode");
    if (!inst) return fmi3Error;
    inst->core.s.phase = PHASE_STEP;
    return fmi3OK;
}

fmi3Status fmi3GetOutputDerivatives(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                                    size_t nValueReferences, const fmi3Int32 orders[], fmi3Float64 values[],
                                    size_t nValues) {
    Instance3 *inst = enter_cs(instance, PHASE_STEP | PHASE_STEP_FAILED | PHASE_TERMINATED | PHASE_ERROR,
                               "fmi3GetOutputDerivatives");
    (void)valueReferences; (void)orders; (void)values; (void)nValues;
    if (!inst) return fmi3Error;
    if (nValueReferences == 0) return fmi3OK;
    return error(inst, "fmi3GetOutputDerivatives: not supported (maxOutputDerivativeOrder = 0)");
}

fmi3Status fmi3DoStep(fmi3Instance instance, fmi3Float64 currentCommunicationPoint, fmi3Float64 communicationStepSize,
                      fmi3Boolean noSetFMUStatePriorToCurrentPoint, fmi3Boolean *eventHandlingNeeded,
                      fmi3Boolean *terminateSimulation, fmi3Boolean *earlyReturn, fmi3Float64 *lastSuccessfulTime) {
    Instance3 *inst = enter_cs(instance, PHASE_STEP, "fmi3DoStep");
    CoreStatus s;
    (void)noSetFMUStatePriorToCurrentPoint;
    if (!inst) return fmi3Error;
    if (!eventHandlingNeeded || !terminateSimulation || !earlyReturn || !lastSuccessfulTime)
        return error(inst, "fmi3DoStep: null pointer for an output argument");
    *eventHandlingNeeded = fmi3False;
    *terminateSimulation = fmi3False;
    *earlyReturn = fmi3False;
    *lastSuccessfulTime = inst->core.s.time;
    /* A refused step (bad arguments, too much work) changes nothing. */
    s = core_check_step(&inst->core, currentCommunicationPoint, communicationStepSize, "fmi3DoStep");
    if (s != CORE_OK) return to_fmi3(s);
    s = core_do_step(&inst->core, currentCommunicationPoint, communicationStepSize);
    /* The integration itself failed: the instance cannot go on (fmi3SetFMUState can restore a saved state). */
    if (s >= CORE_ERROR) inst->core.s.phase = PHASE_STEP_FAILED;
    *lastSuccessfulTime = inst->core.s.time;
    return to_fmi3(s);
}
