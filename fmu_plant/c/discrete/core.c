/* Generic discrete-time core of the block FMUs; see core.h. Never edited per model. */
#include <math.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "core.h"
#include "model_functions.h"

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

void core_invalidate(Core *c) { c->y_valid = 0; }

void core_reset(Core *c, const char *name, CoreLogger logger, void *env, int logging_on) {
    memset(c, 0, sizeof *c);
    c->s.magic = STATE_MAGIC;
    c->s.size = (unsigned int)sizeof(CoreState);
    c->s.phase = PHASE_INSTANTIATED;
    memcpy(c->s.p, MODEL_PARAM_START, sizeof c->s.p);
    memcpy(c->s.u, MODEL_INPUT_START, sizeof c->s.u);
    c->logger = logger;
    c->logger_env = env;
    c->logging_on = logging_on;
    snprintf(c->name, sizeof c->name, "%s", name ? name : "");
}

void core_restart(Core *c) {
    char name[sizeof c->name];
    CoreStateNode *states = c->states;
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
    if (!isfinite(s->start) || !isfinite(s->time)) return "time is not finite";
    if (!(s->steps >= 0.0 && s->steps <= 1e15 && s->steps == floor(s->steps))) return "step count is not an integer";
    if (s->time != s->start + s->steps * MODEL_DT) return "time is not start + steps * dt";
    if (!core_finite(s->x, MODEL_NXD)) return "a state is not finite";
    if (!core_finite(s->u, MODEL_NU)) return "an input is not finite";
    for (int i = 0; i < MODEL_NP; i++) {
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

/* ---- evaluation ----------------------------------------------------------- */

/* blk_step at the current (time, x, u, p), cached until the next change. */
static CoreStatus evaluate(Core *c, const char *function) {
    int code;
    if (c->y_valid) return CORE_OK;
    c->arg[0] = &c->s.time;
    c->arg[1] = c->s.x;
    c->arg[2] = c->s.u;
    c->arg[3] = c->s.p;
    c->res[0] = c->y;
    c->res[1] = c->x_next;
    c->res[2] = &c->status;
    if (blk_step(c->arg, c->res, c->iw, c->w, 0) != 0) {
        core_log(c, CORE_ERROR, "logStatusError", "%s: generated code failed at t = %.17g", function, c->s.time);
        return CORE_ERROR;
    }
    if (!(c->status >= 0.0 && c->status <= (double)MODEL_NSTATUS && c->status == floor(c->status))) {
        core_log(c, CORE_ERROR, "logStatusError", "%s: the block step returned the invalid status %g at t = %.17g",
                 function, c->status, c->s.time);
        return CORE_ERROR;
    }
    code = (int)c->status;
    if (code > 0) {
        core_log(c, CORE_ERROR, "logStatusError", "%s: at t = %.17g: %s", function, c->s.time,
                 MODEL_STATUS_MESSAGES[code - 1]);
        return CORE_ERROR;
    }
    if (!core_finite(c->y, MODEL_NY) || !core_finite(c->x_next, MODEL_NXD)) {
        core_log(c, CORE_ERROR, "logStatusError",
                 "%s: the block's outputs or next state are not finite at t = %.17g", function, c->s.time);
        return CORE_ERROR;
    }
    c->y_valid = 1;
    return CORE_OK;
}

CoreStatus core_outputs(Core *c) { return evaluate(c, "outputs"); }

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
        if (!(value >= MODEL_PARAM_MIN[v->index] && value <= MODEL_PARAM_MAX[v->index])) {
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

CoreStatus core_get_real(Core *c, unsigned int vr, double *value) {
    const VarInfo *v = &MODEL_VARS[vr];
    switch (v->kind) {
    case KIND_STATE:
        *value = c->s.x[v->index];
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
        if (evaluate(c, "get outputs") != CORE_OK) return CORE_ERROR;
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
    c->arg[0] = c->s.p;
    c->res[0] = c->s.x;
    if (blk_init(c->arg, c->res, c->iw, c->w, 0) != 0) {
        core_log(c, CORE_ERROR, "logStatusError", "initialization: generated code failed");
        return CORE_ERROR;
    }
    if (!core_finite(c->s.x, MODEL_NXD)) {
        core_log(c, CORE_ERROR, "logStatusError", "initialization: the initial state is not finite");
        return CORE_ERROR;
    }
    if (!isfinite(c->s.time)) {
        core_log(c, CORE_ERROR, "logStatusError", "initialization: the start time is not finite");
        return CORE_ERROR;
    }
    c->s.start = c->s.time;
    c->s.steps = 0.0;
    core_invalidate(c);
    return CORE_OK;
}

/* ---- stepping ------------------------------------------------------------- */

/* Number of block steps in h, or -1 (logged) when h is not a positive multiple of MODEL_DT. */
static double block_steps(Core *c, double h, const char *function) {
    double n;
    if (!isfinite(h) || h <= 0.0) {
        core_log(c, CORE_ERROR, "logStatusError", "%s: expected a positive finite step size, got %g", function, h);
        return -1.0;
    }
    n = floor(h / MODEL_DT + 0.5);
    if (!(n >= 1.0) || fabs(h - n * MODEL_DT) > 1e-9 * h) {
        core_log(c, CORE_ERROR, "logStatusError",
                 "%s: expected a communication step size that is a multiple of the block step dt = %.17g s, got %.17g s",
                 function, MODEL_DT, h);
        return -1.0;
    }
    if (!(n <= CORE_MAX_BLOCK_STEPS)) {
        core_log(c, CORE_ERROR, "logStatusError",
                 "%s: step size %g is %.3g block steps of dt = %g s, more than the %.0f allowed per call", function, h, n,
                 MODEL_DT, CORE_MAX_BLOCK_STEPS);
        return -1.0;
    }
    return n;
}

CoreStatus core_check_step(Core *c, double t, double h, const char *function) {
    if (block_steps(c, h, function) < 0.0) return CORE_ERROR;
    if (!isfinite(t) || fabs(t - c->s.time) > 1e-9 * (MODEL_DT + fabs(t))) {
        core_log(c, CORE_ERROR, "logStatusError",
                 "%s: expected currentCommunicationPoint = %.17g (the FMU's time), got %.17g", function, c->s.time, t);
        return CORE_ERROR;
    }
    if (!core_finite(c->s.u, MODEL_NU)) {
        core_log(c, CORE_ERROR, "logStatusError", "%s: inputs are not finite", function);
        return CORE_ERROR;
    }
    /* The first block step is evaluated here (and cached for core_do_step): a block that refuses the
     * current point (its status check) refuses the doStep, which then changes nothing. */
    return evaluate(c, function);
}

CoreStatus core_do_step(Core *c, double t, double h) {
    double n;
    if (core_check_step(c, t, h, "doStep") != CORE_OK) return CORE_ERROR;
    n = block_steps(c, h, "doStep");
    for (double i = 0.0; i < n; i += 1.0) {
        if (evaluate(c, "doStep") != CORE_OK) return CORE_ERROR;
        memcpy(c->s.x, c->x_next, sizeof c->s.x);
        c->s.steps += 1.0;
        c->s.time = c->s.start + c->s.steps * MODEL_DT;
        core_invalidate(c);
    }
    return CORE_OK;
}

/* ---- Model Exchange and derivatives: not offered by a discrete block ------ */

CoreStatus core_derivatives(Core *c) {
    core_log(c, CORE_ERROR, "logStatusError", "derivatives: a discrete-time block has no continuous states");
    return CORE_ERROR;
}

CoreStatus core_set_states(Core *c, const double *x, size_t nx) {
    (void)x;
    (void)nx;
    core_log(c, CORE_ERROR, "logStatusError", "set states: a discrete-time block has no continuous states");
    return CORE_ERROR;
}

CoreStatus core_directional_derivative(Core *c, const unsigned int *unknowns, size_t n_unknown,
                                       const unsigned int *knowns, size_t n_known,
                                       const double *seed, double *sensitivity) {
    (void)unknowns; (void)n_unknown; (void)knowns; (void)n_known; (void)seed; (void)sensitivity;
    core_log(c, CORE_ERROR, "logStatusError",
             "getDirectionalDerivative: not provided by this block FMU (providesDirectionalDerivative = false)");
    return CORE_ERROR;
}
