/* Generic model core; see core.h. Never edited per model. */
#include <math.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "core.h"
#include "model_functions.h"

#define PARAM(c, name_index) ((c)->s.p[(name_index)])

int core_finite(const double *v, size_t n) {
    for (size_t i = 0; i < n; i++) {
        if (!isfinite(v[i])) return 0;
    }
    return 1;
}

void core_log(Core *c, CoreStatus status, const char *category, const char *fmt, ...) {
    char message[1024];
    va_list ap;
    if (!c || !c->logger) return;
    if (!c->logging_on && status == CORE_OK) return;
    va_start(ap, fmt);
    vsnprintf(message, sizeof message, fmt, ap);
    va_end(ap);
    c->logger(c->logger_env, (int)status, category, message);
}

void core_invalidate(Core *c) { c->y_valid = c->xdot_valid = 0; }

void core_reset(Core *c, const char *name, CoreLogger logger, void *env, int logging_on) {
    memset(c, 0, sizeof *c);
    c->s.magic = STATE_MAGIC;
    c->s.size = (unsigned int)sizeof(CoreState);
    c->s.phase = PHASE_INSTANTIATED;
    memcpy(c->s.p, MODEL_PARAM_START, sizeof c->s.p);
    c->logger = logger;
    c->logger_env = env;
    c->logging_on = logging_on;
    snprintf(c->name, sizeof c->name, "%s", name ? name : "");
}

void core_restart(Core *c) {
    char name[sizeof c->name]; /* core_reset clears c->name before it copies the name in */
    CoreStateNode *states = c->states; /* the importer still holds these */
    memcpy(name, c->name, sizeof name);
    core_reset(c, name, c->logger, c->logger_env, c->logging_on);
    c->states = states;
}

/* ---- FMU states ----------------------------------------------------------- */

static int single_known_phase(int phase) {
    return phase > 0 && phase <= PHASE_STEP_FAILED && (phase & (phase - 1)) == 0;
}

const char *core_state_problem(const CoreState *s) {
    if (!s) return "null state";
    if (s->magic != STATE_MAGIC || s->size != sizeof(CoreState)) return "not a state of this FMU (magic or size)";
    if (!single_known_phase(s->phase)) return "unknown phase";
    if (!isfinite(s->time)) return "time is not finite";
    if (!core_finite(s->x, MODEL_NX)) return "a state is not finite";
    if (!core_finite(s->u, MODEL_NU)) return "an input is not finite";
    for (int i = 0; i < MODEL_NP; i++) {
        /* also false for NaN */
        if (!(s->p[i] >= MODEL_PARAM_MIN[i] && s->p[i] <= MODEL_PARAM_MAX[i])) return "a parameter is outside its min/max";
    }
    return NULL;
}

CoreState *core_state_new(Core *c) {
    CoreStateNode *n = (CoreStateNode *)calloc(1, sizeof *n);
    if (!n) return NULL;
    n->owner = c;
    n->next = c->states;
    if (c->states) c->states->prev = n;
    c->states = n;
    return &n->s;
}

int core_state_owned(const Core *c, const void *s) {
    for (const CoreStateNode *n = c->states; n; n = n->next) {
        if ((const void *)n == s) return 1;
    }
    return 0;
}

int core_state_free(Core *c, void *s) {
    CoreStateNode *n = (CoreStateNode *)s;
    if (!core_state_owned(c, s)) return 0;
    if (n->prev) n->prev->next = n->next;
    else c->states = n->next;
    if (n->next) n->next->prev = n->prev;
    memset(n, 0, sizeof *n);
    free(n);
    return 1;
}

void core_free_states(Core *c) {
    while (c->states) core_state_free(c, c->states);
}

int core_phase_allowed(Core *c, int allowed, const char *function) {
    if (c->s.phase & allowed) return 1;
    core_log(c, CORE_ERROR, "logStatusError", "%s: illegal call sequence (not allowed in the current state %d)",
             function, c->s.phase);
    return 0;
}

CoreStatus core_check_vrs(Core *c, const unsigned int *vr, size_t nvr, const void *values,
                          const char *function) {
    if (nvr == 0) return CORE_OK;
    if (!vr || !values) {
        core_log(c, CORE_ERROR, "logStatusError", "%s: null pointer for %zu value references", function, nvr);
        return CORE_ERROR;
    }
    for (size_t i = 0; i < nvr; i++) {
        if (vr[i] >= MODEL_NVARS) {
            core_log(c, CORE_ERROR, "logStatusError", "%s: unknown value reference %u", function, vr[i]);
            return CORE_ERROR;
        }
    }
    return CORE_OK;
}

/* Runs one generated function with up to 4 inputs and 2 outputs. */
typedef int (*GeneratedFn)(const double **, double **, long long int *, double *, int);

static CoreStatus call_fn(Core *c, GeneratedFn fn, const char *what, const double *a0, const double *a1,
                          const double *a2, const double *a3, double *r0, double *r1) {
    c->arg[0] = a0;
    if (MODEL_SZ_ARG > 1) c->arg[1] = a1;
    if (MODEL_SZ_ARG > 2) c->arg[2] = a2;
    if (MODEL_SZ_ARG > 3) c->arg[3] = a3;
    c->res[0] = r0;
    if (MODEL_SZ_RES > 1) c->res[1] = r1;
    if (fn(c->arg, c->res, c->iw, c->w, 0) != 0) {
        core_log(c, CORE_ERROR, "logStatusError", "%s: generated code failed", what);
        return CORE_ERROR;
    }
    return CORE_OK;
}

CoreStatus core_set_real(Core *c, unsigned int vr, double value) {
    const VarInfo *v = &MODEL_VARS[vr];
    const char *name = MODEL_VAR_NAMES[vr];
    if (!isfinite(value)) {
        core_log(c, CORE_ERROR, "logStatusError", "set %s: expected a finite value, got %g", name, value);
        return CORE_ERROR;
    }
    switch (v->kind) {
    case KIND_INPUT:
        c->s.u[v->index] = value;
        break;
    case KIND_PARAMETER: {
        int before_init = c->s.phase & (PHASE_INSTANTIATED | PHASE_INITIALIZATION);
        if (v->variability == VAR_FIXED && !before_init) {
            core_log(c, CORE_ERROR, "logStatusError",
                     "set %s: a fixed parameter can only be set before initialization ends", name);
            return CORE_ERROR;
        }
        if (value < MODEL_PARAM_MIN[v->index] || value > MODEL_PARAM_MAX[v->index]) {
            core_log(c, CORE_ERROR, "logStatusError", "set %s: expected a value in [%g, %g], got %g", name,
                     MODEL_PARAM_MIN[v->index], MODEL_PARAM_MAX[v->index], value);
            return CORE_ERROR;
        }
        c->s.p[v->index] = value;
        break;
    }
    default:
        core_log(c, CORE_ERROR, "logStatusError", "set %s: this variable is calculated and cannot be set", name);
        return CORE_ERROR;
    }
    core_invalidate(c);
    return CORE_OK;
}

CoreStatus core_outputs(Core *c) {
    if (c->y_valid) return CORE_OK;
    if (call_fn(c, (GeneratedFn)tp_out, "outputs", c->s.x, c->s.u, c->s.p, NULL, c->y, NULL) != CORE_OK)
        return CORE_ERROR;
    if (!core_finite(c->y, MODEL_NY)) {
        core_log(c, CORE_ERROR, "logStatusError",
                 "outputs are not finite at t = %g (the states or inputs are out of the model's range)", c->s.time);
        return CORE_ERROR;
    }
    c->y_valid = 1;
    return CORE_OK;
}

CoreStatus core_derivatives(Core *c) {
    if (c->xdot_valid) return CORE_OK;
    if (call_fn(c, (GeneratedFn)tp_rhs, "derivatives", c->s.x, c->s.u, c->s.p, NULL, c->xdot, NULL) != CORE_OK)
        return CORE_ERROR;
    if (!core_finite(c->xdot, MODEL_NX)) {
        core_log(c, CORE_ERROR, "logStatusError", "derivatives are not finite at t = %g", c->s.time);
        return CORE_ERROR;
    }
    c->xdot_valid = 1;
    return CORE_OK;
}

CoreStatus core_get_real(Core *c, unsigned int vr, double *value) {
    const VarInfo *v = &MODEL_VARS[vr];
    switch (v->kind) {
    case KIND_STATE:
        *value = c->s.x[v->index];
        return CORE_OK;
    case KIND_DERIVATIVE:
        if (core_derivatives(c) != CORE_OK) return CORE_ERROR;
        *value = c->xdot[v->index];
        return CORE_OK;
    case KIND_INPUT:
        *value = c->s.u[v->index];
        return CORE_OK;
    case KIND_OUTPUT:
        if (c->s.phase & PHASE_INSTANTIATED) {
            core_log(c, CORE_ERROR, "logStatusError", "get %s: outputs are defined after initialization starts",
                     MODEL_VAR_NAMES[vr]);
            return CORE_ERROR;
        }
        if (core_outputs(c) != CORE_OK) return CORE_ERROR;
        *value = c->y[v->index];
        return CORE_OK;
    case KIND_PARAMETER:
        *value = c->s.p[v->index];
        return CORE_OK;
    default:
        return CORE_ERROR;
    }
}

CoreStatus core_initialize(Core *c) {
    double residual = 0.0;
    if (call_fn(c, (GeneratedFn)tp_init, "initialization", c->s.p, NULL, NULL, NULL, c->s.x, &residual) != CORE_OK)
        return CORE_ERROR;
    core_invalidate(c);
    if (!core_finite(c->s.x, MODEL_NX) || !(residual <= MODEL_INIT_TOLERANCE)) {
        core_log(c, CORE_ERROR, "logStatusError",
                 "initialization: the arm tips cannot reach their contact points with these start values "
                 "(constraint residual %g m, expected <= %g m); check arm*.q0, arm*.base.*, object.length",
                 residual, MODEL_INIT_TOLERANCE);
        return CORE_ERROR;
    }
    return CORE_OK;
}

CoreStatus core_set_states(Core *c, const double *x, size_t nx) {
    if (nx != MODEL_NX) {
        core_log(c, CORE_ERROR, "logStatusError", "set states: expected %d states, got %zu", MODEL_NX, nx);
        return CORE_ERROR;
    }
    if (!x) {
        core_log(c, CORE_ERROR, "logStatusError", "set states: null pointer");
        return CORE_ERROR;
    }
    if (!core_finite(x, nx)) {
        core_log(c, CORE_ERROR, "logStatusError", "set states: expected finite values");
        return CORE_ERROR;
    }
    memcpy(c->s.x, x, sizeof c->s.x);
    core_invalidate(c);
    return CORE_OK;
}

CoreStatus core_check_step(Core *c, double t, double h, const char *function) {
    double hmax = c->s.p[MODEL_P_SOLVER_H];
    int implicit = c->s.p[MODEL_P_SOLVER_METHOD] >= 0.5;
    double cap = implicit ? CORE_MAX_STEPS_IMPLICIT : CORE_MAX_STEPS_EXPLICIT;
    double n_sub;
    if (!isfinite(h) || h <= 0.0) {
        core_log(c, CORE_ERROR, "logStatusError", "%s: expected a positive finite step size, got %g", function, h);
        return CORE_ERROR;
    }
    if (!isfinite(t) || fabs(t - c->s.time) > 1e-9 * (1.0 + fabs(t)) + 1e-12) {
        core_log(c, CORE_ERROR, "logStatusError",
                 "%s: expected currentCommunicationPoint = %.17g (the FMU's time), got %.17g", function, c->s.time, t);
        return CORE_ERROR;
    }
    if (!core_finite(c->s.u, MODEL_NU)) {
        core_log(c, CORE_ERROR, "logStatusError", "%s: inputs are not finite", function);
        return CORE_ERROR;
    }
    if (!(hmax >= MODEL_PARAM_MIN[MODEL_P_SOLVER_H] && hmax <= MODEL_PARAM_MAX[MODEL_P_SOLVER_H])) {
        core_log(c, CORE_ERROR, "logStatusError", "%s: solver.h = %g is outside [%g, %g]", function, hmax,
                 MODEL_PARAM_MIN[MODEL_P_SOLVER_H], MODEL_PARAM_MAX[MODEL_P_SOLVER_H]);
        return CORE_ERROR;
    }
    n_sub = ceil(h / hmax - 1e-9); /* compared as a double: never converted while it may overflow */
    if (!(n_sub <= cap)) {
        core_log(c, CORE_ERROR, "logStatusError",
                 "%s: step size %g needs %.3g internal steps of solver.h = %g, more than the %.0f allowed per call "
                 "with solver.method = %s (take communication steps of at most %g s, or raise solver.h)",
                 function, h, n_sub, hmax, cap, implicit ? "1 (Radau IIA)" : "0 (RK4)", cap * hmax);
        return CORE_ERROR;
    }
    return CORE_OK;
}

CoreStatus core_do_step(Core *c, double t, double h) {
    int implicit = c->s.p[MODEL_P_SOLVER_METHOD] >= 0.5;
    GeneratedFn fn = implicit ? (GeneratedFn)tp_radau : (GeneratedFn)tp_rk4;
    long n_sub;
    double dt;
    if (core_check_step(c, t, h, "doStep") != CORE_OK) return CORE_ERROR;
    n_sub = (long)ceil(h / c->s.p[MODEL_P_SOLVER_H] - 1e-9); /* <= the cap (core_check_step) */
    if (n_sub < 1) n_sub = 1;
    dt = h / (double)n_sub;
    for (long i = 0; i < n_sub; i++) {
        if (call_fn(c, fn, "integration step", c->s.x, c->s.u, c->s.p, &dt, c->scratch, NULL) != CORE_OK)
            return CORE_ERROR;
        if (!core_finite(c->scratch, MODEL_NX)) {
            core_log(c, CORE_ERROR, "logStatusError",
                     "doStep: the state became non-finite at t = %g (try a smaller solver.h or solver.method = 1)",
                     c->s.time + i * dt);
            return CORE_ERROR;
        }
        memcpy(c->s.x, c->scratch, sizeof c->s.x);
    }
    c->s.time = t + h;
    core_invalidate(c);
    return CORE_OK;
}

CoreStatus core_directional_derivative(Core *c, const unsigned int *unknowns, size_t n_unknown,
                                       const unsigned int *knowns, size_t n_known,
                                       const double *seed, double *sensitivity) {
    if ((n_unknown && (!unknowns || !sensitivity)) || (n_known && (!knowns || !seed))) {
        core_log(c, CORE_ERROR, "logStatusError", "getDirectionalDerivative: null pointer");
        return CORE_ERROR;
    }
    for (size_t k = 0; k < n_known; k++) {
        if (knowns[k] >= MODEL_NVARS ||
            (MODEL_VARS[knowns[k]].kind != KIND_STATE && MODEL_VARS[knowns[k]].kind != KIND_INPUT)) {
            core_log(c, CORE_ERROR, "logStatusError",
                     "getDirectionalDerivative: expected a state or input as known, got value reference %u", knowns[k]);
            return CORE_ERROR;
        }
        if (!isfinite(seed[k])) {
            core_log(c, CORE_ERROR, "logStatusError", "getDirectionalDerivative: seed is not finite");
            return CORE_ERROR;
        }
    }
    for (size_t r = 0; r < n_unknown; r++) {
        unsigned int vr = unknowns[r];
        if (vr >= MODEL_NVARS || (MODEL_VARS[vr].kind != KIND_DERIVATIVE && MODEL_VARS[vr].kind != KIND_OUTPUT &&
                                  MODEL_VARS[vr].kind != KIND_STATE)) {
            core_log(c, CORE_ERROR, "logStatusError",
                     "getDirectionalDerivative: expected an output or derivative as unknown, got value reference %u", vr);
            return CORE_ERROR;
        }
    }
    memset(c->seed, 0, sizeof c->seed);
    for (size_t k = 0; k < n_known; k++) {
        const VarInfo *vk = &MODEL_VARS[knowns[k]];
        c->seed[vk->kind == KIND_STATE ? vk->index : MODEL_NX + vk->index] += seed[k];
    }
    c->arg[0] = c->s.x;
    c->arg[1] = c->s.u;
    c->arg[2] = c->s.p;
    c->arg[3] = c->seed;
    c->arg[4] = c->seed + MODEL_NX;
    c->res[0] = c->sens;
    c->res[1] = c->sens + MODEL_NX;
    if (tp_fwd(c->arg, c->res, c->iw, c->w, 0) != 0) {
        core_log(c, CORE_ERROR, "logStatusError", "getDirectionalDerivative: generated code failed");
        return CORE_ERROR;
    }
    for (size_t r = 0; r < n_unknown; r++) {
        const VarInfo *vu = &MODEL_VARS[unknowns[r]];
        if (vu->kind == KIND_STATE) /* a state output: the identity on itself */
            sensitivity[r] = c->seed[vu->index];
        else
            sensitivity[r] = c->sens[vu->kind == KIND_DERIVATIVE ? vu->index : MODEL_NX + vu->index];
    }
    return CORE_OK;
}
