/* Generic model core shared by the FMI 2.0 and FMI 3.0 wrappers.
 *
 * Never edited per model: everything model-specific comes from the generated
 * "model_data.h" (sizes, variable table, start values) and the CasADi-generated
 * functions declared in "model_functions.h":
 *   tp_init(p) -> (x0, residual)          consistent initial state
 *   tp_rhs(x, u, p) -> xdot               state derivatives
 *   tp_out(x, u, p) -> y                  outputs
 *   tp_fwd(x, u, p, dx, du) -> (dxdot, dy)  forward directional derivative
 *   tp_rk4(x, u, p, h) -> x_next          one explicit RK4 step
 *   tp_radau(x, u, p, h) -> x_next        one implicit Radau IIA step
 *
 * The FMU state is the plain-data struct CoreState, so getting, setting and
 * serializing it is a memcpy.
 */
#ifndef TENTACLE_CORE_H
#define TENTACLE_CORE_H

#include <stddef.h>
#include "model_data.h"

typedef enum { CORE_OK = 0, CORE_WARNING = 1, CORE_DISCARD = 2, CORE_ERROR = 3, CORE_FATAL = 4 } CoreStatus;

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

#define STATE_MAGIC 0x54504c31u /* "TPL1" */

typedef struct {
    unsigned int magic;
    unsigned int size;
    int phase;
    double time;
    double x[MODEL_NX];
    double u[MODEL_NU];
    double p[MODEL_NP];
} CoreState;

/* Work bound of one doStep: at most this many internal steps of at most
 * solver.h each, by integration method (solver.method). A longer
 * communication step (h > cap * solver.h) is refused with a message before any
 * work, so one call takes at most ~1e6 RK4 or ~1e4 Radau IIA steps (a few
 * seconds for the 2x7 models). */
#define CORE_MAX_STEPS_EXPLICIT 1000000.0
#define CORE_MAX_STEPS_IMPLICIT 10000.0

/* An FMU state handed out to the importer: tracked per instance, so the ones
 * still held at FreeInstance are freed with it. */
typedef struct CoreStateNode CoreStateNode;

typedef void (*CoreLogger)(void *env, int status, const char *category, const char *message);

typedef struct {
    CoreState s;
    /* Caches derived from s (invalidated on every change). */
    double y[MODEL_NY];
    double xdot[MODEL_NX];
    int y_valid, xdot_valid;
    double seed[MODEL_NX + MODEL_NU];
    double sens[MODEL_NX + MODEL_NY];
    /* Work memory of the generated functions. */
    const double *arg[MODEL_SZ_ARG];
    double *res[MODEL_SZ_RES];
    long long int iw[MODEL_SZ_IW];
    double w[MODEL_SZ_W];
    double scratch[2 * MODEL_NX];
    /* Logging. */
    CoreLogger logger;
    void *logger_env;
    int logging_on;
    char name[128];
    /* FMU states allocated for this instance (freed at FreeInstance). */
    CoreStateNode *states;
} Core;

struct CoreStateNode {
    CoreState s; /* first member: the FMU state pointer is a CoreState pointer */
    Core *owner;
    CoreStateNode *prev, *next;
};

extern const VarInfo MODEL_VARS[MODEL_NVARS];
extern const char *const MODEL_VAR_NAMES[MODEL_NVARS];
extern const double MODEL_PARAM_START[MODEL_NP];
extern const double MODEL_PARAM_MIN[MODEL_NP];
extern const double MODEL_PARAM_MAX[MODEL_NP];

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
/* Arguments and work bound of a doStep; CORE_OK when core_do_step may integrate. */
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
 * known phase, finite time, finite states and inputs, parameters within their
 * declared min/max), else what is wrong with it. */
const char *core_state_problem(const CoreState *s);
CoreState *core_state_new(Core *c);
/* Whether s was allocated for c and not freed yet (found by address, never dereferenced otherwise). */
int core_state_owned(const Core *c, const void *s);
/* Frees s and returns 1 if core_state_owned(c, s), else returns 0. */
int core_state_free(Core *c, void *s);
void core_free_states(Core *c);

#endif
