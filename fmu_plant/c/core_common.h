/* What the continuous plant core (core.h) and the discrete-time block core
 * (discrete/core.h) share: the variable table, the phases, the status codes and
 * the core API that the generic FMI 2.0 / 3.0 wrappers call. Never edited per
 * model.
 *
 * Included by each core's core.h before it defines its own plain-data structs:
 *   struct CoreState { unsigned int magic, size; int phase; double time; ...
 *                      double x[...], u[MODEL_NU], p[MODEL_NP]; };
 *   struct Core { CoreState s; ... CoreLogger logger; void *logger_env;
 *                 int logging_on; char name[...]; CoreStateNode *states; };
 * and STATE_MAGIC. core_common.c holds the logic of both cores that depends on
 * these members only; it is compiled with the core.h of the FMU (the FMU's
 * sources are one flat folder).
 */
#ifndef TENTACLE_CORE_COMMON_H
#define TENTACLE_CORE_COMMON_H

#include <stddef.h>
#include "model_data.h"

typedef enum { CORE_OK = 0, CORE_WARNING = 1, CORE_DISCARD = 2, CORE_ERROR = 3, CORE_FATAL = 4 } CoreStatus;

/* Mirrored by KIND_CODES and VARIABILITY_CODES of fmu_plant/variables.py. */
typedef enum {
    KIND_STATE = 0, KIND_DERIVATIVE = 1, KIND_INPUT = 2, KIND_OUTPUT = 3, KIND_PARAMETER = 4
} VarKind;

typedef enum { VAR_CONTINUOUS = 0, VAR_TUNABLE = 1, VAR_FIXED = 2 } VarVariability;

typedef struct {
    unsigned char kind;
    unsigned char variability;
    int index;
} VarInfo;

/* Phases of the instance; each FMI wrapper maps its own states onto these. */
typedef enum {
    PHASE_INSTANTIATED = 1 << 0,
    PHASE_INITIALIZATION = 1 << 1,
    PHASE_STEP = 1 << 2,          /* CS: step complete */
    PHASE_EVENT = 1 << 3,         /* ME: event mode */
    PHASE_CONTINUOUS = 1 << 4,    /* ME: continuous-time mode */
    PHASE_TERMINATED = 1 << 5,
    PHASE_ERROR = 1 << 6,
    PHASE_STEP_FAILED = 1 << 7
} Phase;

typedef struct CoreState CoreState;
typedef struct Core Core;

/* An FMU state handed out to the importer: tracked per instance, so the ones
 * still held at FreeInstance are freed with it (defined in core_common.c). */
typedef struct CoreStateNode CoreStateNode;

typedef void (*CoreLogger)(void *env, int status, const char *category, const char *message);

extern const VarInfo MODEL_VARS[MODEL_NVARS];
extern const char *const MODEL_VAR_NAMES[MODEL_NVARS];
extern const double MODEL_PARAM_START[MODEL_NP];
extern const double MODEL_PARAM_MIN[MODEL_NP];
extern const double MODEL_PARAM_MAX[MODEL_NP];

/* ---- the core API (wrappers) ---------------------------------------------- */

void core_reset(Core *c, const char *name, CoreLogger logger, void *env, int logging_on);
/* Back to the instantiated state; the name and the logger survive (fmi*Reset). */
void core_restart(Core *c);
void core_log(Core *c, CoreStatus status, const char *category, const char *fmt, ...);
int core_phase_allowed(Core *c, int allowed, const char *function);
CoreStatus core_check_vrs(Core *c, const unsigned int *vr, size_t nvr, const void *values,
                          const char *function);
CoreStatus core_set_real(Core *c, unsigned int vr, double value);
CoreStatus core_get_real(Core *c, unsigned int vr, double *value);
CoreStatus core_initialize(Core *c);
/* Arguments and work bound of a doStep; CORE_OK when core_do_step may step. */
CoreStatus core_check_step(Core *c, double t, double h, const char *function);
CoreStatus core_do_step(Core *c, double t, double h);
CoreStatus core_derivatives(Core *c);
CoreStatus core_outputs(Core *c);
CoreStatus core_set_states(Core *c, const double *x, size_t nx);
CoreStatus core_directional_derivative(Core *c, const unsigned int *unknowns, size_t n_unknown,
                                       const unsigned int *knowns, size_t n_known,
                                       const double *seed, double *sensitivity);
void core_invalidate(Core *c);
int core_finite(const double *v, size_t n);
/* NULL if s is a complete, consistent state of this model (magic, size, one
 * known phase, consistent finite time, finite states and inputs, parameters
 * within their declared min/max), else what is wrong with it. */
const char *core_state_problem(const CoreState *s);
CoreState *core_state_new(Core *c);
/* Whether s was allocated for c and not freed yet (found by address, never dereferenced otherwise). */
int core_state_owned(const Core *c, const void *s);
/* Frees s and returns 1 if core_state_owned(c, s), else returns 0. */
int core_state_free(Core *c, void *s);
void core_free_states(Core *c);

/* ---- shared checks of the specific cores ---------------------------------- */

/* CORE_OK if h is a positive finite communication step size, else logged. */
CoreStatus core_check_step_size(Core *c, double h, const char *function);
/* CORE_OK if t is the FMU's time within tolerance and the inputs are finite, else logged. */
CoreStatus core_check_communication_point(Core *c, double t, double tolerance, const char *function);

/* ---- provided by each specific core for the shared code ------------------- */

/* Start values beyond the parameters' (core_reset has cleared c and set s.p). */
void core_reset_model(Core *c);
/* NULL if the time of s (and what it is made of) is consistent, else what is wrong with it. */
const char *core_time_problem(const CoreState *s);

#endif
