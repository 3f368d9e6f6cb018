/* Generic continuous-time model core of the plant; see core.h. Never edited per model.
 * What it shares with the block core is in core_common.c. */
#include <math.h>
#include <string.h>

#include "core.h"
#include "model_functions.h"

void core_invalidate(Core *c) { c->y_valid = c->xdot_valid = 0; }

/* The inputs start at 0 (core_reset clears the instance). */
void core_reset_model(Core *c) { (void)c; }

const char *core_time_problem(const CoreState *s) {
    return isfinite(s->time) ? NULL : "time is not finite";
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
    if (core_check_step_size(c, h, function) != CORE_OK ||
        core_check_communication_point(c, t, 1e-9 * (1.0 + fabs(t)) + 1e-12, function) != CORE_OK)
        return CORE_ERROR;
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
