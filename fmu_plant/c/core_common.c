/* The logic both cores share; see core_common.h. Never edited per model.
 * Compiled with the core.h of the FMU (plant or block), whose CoreState and
 * Core it works on through their common members. */
#include <math.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "core.h"

struct CoreStateNode {
    CoreState s; /* first member: the FMU state pointer is a CoreState pointer */
    Core *owner;
    CoreStateNode *prev, *next;
};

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

void core_reset(Core *c, const char *name, CoreLogger logger, void *env, int logging_on) {
    memset(c, 0, sizeof *c);
    c->s.magic = STATE_MAGIC;
    c->s.size = (unsigned int)sizeof(CoreState);
    c->s.phase = PHASE_INSTANTIATED;
    memcpy(c->s.p, MODEL_PARAM_START, sizeof c->s.p);
    core_reset_model(c);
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
    const char *time_problem;
    if (!s) return "null state";
    if (s->magic != STATE_MAGIC || s->size != sizeof(CoreState)) return "not a state of this FMU (magic or size)";
    if (!single_known_phase(s->phase)) return "unknown phase";
    time_problem = core_time_problem(s);
    if (time_problem) return time_problem;
    if (!core_finite(s->x, sizeof s->x / sizeof s->x[0])) return "a state is not finite";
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

/* ---- call checks ---------------------------------------------------------- */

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

CoreStatus core_check_step_size(Core *c, double h, const char *function) {
    if (!isfinite(h) || h <= 0.0) {
        core_log(c, CORE_ERROR, "logStatusError", "%s: expected a positive finite step size, got %g", function, h);
        return CORE_ERROR;
    }
    return CORE_OK;
}

CoreStatus core_check_communication_point(Core *c, double t, double tolerance, const char *function) {
    if (!isfinite(t) || fabs(t - c->s.time) > tolerance) {
        core_log(c, CORE_ERROR, "logStatusError",
                 "%s: expected currentCommunicationPoint = %.17g (the FMU's time), got %.17g", function, c->s.time, t);
        return CORE_ERROR;
    }
    if (!core_finite(c->s.u, MODEL_NU)) {
        core_log(c, CORE_ERROR, "logStatusError", "%s: inputs are not finite", function);
        return CORE_ERROR;
    }
    return CORE_OK;
}

/* ---- variables (value references checked by core_check_vrs) -------------- */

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
        core_log(c, CORE_ERROR, "logStatusError", "get %s: unknown variable kind %d", MODEL_VAR_NAMES[vr], v->kind);
        return CORE_ERROR;
    }
}
