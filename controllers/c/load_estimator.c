/* controllers.load_estimation.LoadEstimator.step as a native step (controllers.block.NativeStep).

   The same operations in the same order as the Python step, on the same doubles (libm's expm1, which
   Python's math.expm1 calls; built with -ffp-contract=off), so the estimate is the same bit for bit. */

#include <math.h>

typedef struct {
    const double *inputs; /* object.dx, object.dz, then F.x, F.z of each contact */
    double *output;       /* [m_hat] */
    long long n_inputs;
    /* configuration */
    double g, prior_mass, time_constant, min_mass, max_mass, free_fall_fraction;
    /* state (LoadEstimator.reset) */
    long long has_prev, started;
    double t_prev, vx, vz, phx, phz, yx, yz, estimate;
} load_estimator;

/* 0: stepped; 1: a non-finite input; 2: t did not increase. */
int load_estimator_step(load_estimator *s, double t) {
    const double *u = s->inputs;
    for (long long i = 0; i < s->n_inputs; ++i)
        if (!isfinite(u[i])) return 1;
    double vx = u[0], vz = u[1], rx = 0.0, rz = 0.0;
    for (long long i = 2; i < s->n_inputs; i += 2) rx += u[i];
    for (long long i = 3; i < s->n_inputs; i += 2) rz += u[i];
    if (s->has_prev) {
        double h = t - s->t_prev;
        if (!(h > 0.0)) return 2;
        double g_h = s->g * h;
        if (!s->started) {
            s->phz = g_h;
            s->yz = s->prior_mass * g_h;
            s->started = 1;
        }
        double beta = -expm1(-h / s->time_constant);
        s->phx += beta * (vx - s->vx - s->phx);
        s->phz += beta * (vz - s->vz + g_h - s->phz);
        s->yx += beta * (h * rx - s->yx);
        s->yz += beta * (h * rz - s->yz);
        double excitation = s->phx * s->phx + s->phz * s->phz;
        double threshold = s->free_fall_fraction * g_h;
        if (excitation > threshold * threshold) {
            double ratio = (s->phx * s->yx + s->phz * s->yz) / excitation;
            double m = s->min_mass > ratio ? s->min_mass : ratio; /* Python's min(max(ratio, lo), hi) */
            s->estimate = s->max_mass < m ? s->max_mass : m;
        }
    }
    s->has_prev = 1;
    s->t_prev = t;
    s->vx = vx;
    s->vz = vz;
    s->output[0] = s->estimate;
    return 0;
}
