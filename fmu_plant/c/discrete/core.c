/* Generic discrete-time core of the block FMUs; see core.h. Never edited per model.
 * What it shares with the plant core is in ../core_common.c. */
#include <math.h>
#include <string.h>

#include "core.h"
#include "model_functions.h"

void core_invalidate(Core *c) { c->y_valid = 0; }

void core_reset_model(Core *c) { memcpy(c->s.u, MODEL_INPUT_START, sizeof c->s.u); }

const char *core_time_problem(const CoreState *s) {
    if (!isfinite(s->start) || !isfinite(s->time)) return "time is not finite";
    if (!(s->steps >= 0.0 && s->steps <= 1e15 && s->steps == floor(s->steps))) return "step count is not an integer";
    /* before initialization the start time is not fixed yet (fmi2SetupExperiment sets time only) */
    if (s->phase != PHASE_INSTANTIATED && s->time != s->start + s->steps * MODEL_DT)
        return "time is not start + steps * dt";
    return NULL;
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

CoreStatus core_outputs(Core *c) { return evaluate(c, "get outputs"); }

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
    if (core_check_step_size(c, h, function) != CORE_OK) return -1.0;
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
    if (block_steps(c, h, function) < 0.0 ||
        core_check_communication_point(c, t, 1e-9 * (MODEL_DT + fabs(t)), function) != CORE_OK)
        return CORE_ERROR;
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
