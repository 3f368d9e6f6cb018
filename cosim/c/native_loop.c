/* The master's communication loop in C, for blocks that offer a native step (cosim.native_loop).

   The same iteration as cosim.master.Master.run (Gauss-Seidel, every block at every step):
       t = t0 + k h; bus[0] = t; the plant's outputs into the bus;
       per stage, in dependency order: gather its inputs from the bus, step it, its outputs into the bus;
       the bus into row k of the table; the divergence check's native part on it;
       unless k is the last point: gather the plant's inputs, set them, do the step [t, t + h].
   The blocks and the wiring stay the master's: this file knows no block, only function pointers,
   buffers and the index arrays the master computed once. It is never edited per block.

   native_run() runs a range of iterations and returns to Python on anything it does not decide itself
   (a stage's or the plant's failure, a row the check flags): Python then explains it (the block's own
   error, the Python check's message) or resumes the loop. */

#define _POSIX_C_SOURCE 199309L /* clock_gettime */

#include <math.h>
#include <stddef.h>
#include <stdint.h>
#include <string.h>
#include <time.h>

#include "fmi2FunctionTypes.h"
#include "fmi3FunctionTypes.h"

/* What native_run() returns. */
enum { NATIVE_DONE = 0, NATIVE_STAGE_FAILED = 1, NATIVE_PLANT_FAILED = 2, NATIVE_CHECK_FLAGGED = 3 };
/* Which plant call failed (native_loop.where for NATIVE_PLANT_FAILED). */
enum { PLANT_GET = 0, PLANT_SET = 1, PLANT_STEP = 2 };

/* A block's native step: 0 when it stepped, otherwise a code the block explains in Python. */
typedef int (*native_step_fn)(void *state, double t);

typedef struct {
    native_step_fn step;
    void *state;
    const int64_t *in_cols; /* bus column of each input */
    double *in;             /* the block's input buffer */
    int64_t n_in;
    const double *out;      /* the buffer its step writes its outputs into */
    int64_t out_col;        /* first bus column of its outputs */
    int64_t n_out;
} native_stage;

typedef struct {
    int32_t fmi_version; /* 2 or 3 */
    void *instance;
    void *get_real;      /* fmi2GetReal / fmi3GetFloat64 */
    void *set_real;      /* fmi2SetReal / fmi3SetFloat64 */
    void *do_step;       /* fmi2DoStep / fmi3DoStep */
    const uint32_t *in_vr;
    int64_t n_in;
    double *in;
    const int64_t *in_cols;
    const uint32_t *out_vr;
    int64_t n_out;
    int64_t out_col;
    /* fmi3DoStep's output arguments */
    fmi3Boolean *event_needed, *terminate, *early_return;
    fmi3Float64 *last_time;
} native_plant;

typedef struct {
    int32_t finite;          /* flag a row with a non-finite value */
    int64_t n_upper;         /* flag a row with row[upper_cols[i]] > upper_limits[i] */
    const int64_t *upper_cols;
    const double *upper_limits;
    int64_t n_nonzero;       /* flag a row with row[nonzero_cols[i]] != 0 */
    const int64_t *nonzero_cols;
} native_check;

typedef struct {
    double *bus;
    int64_t width;
    double *data;            /* rows of width doubles */
    double t0, h;
    int64_t n_stages;
    native_stage *stages;
    native_plant plant;
    native_check check;
    double *part_seconds;    /* NULL, or n_stages + 3 accumulators: plant get, stages, record+check, plant set+step */
    /* set by native_run */
    int64_t k;               /* the iteration it stopped in (k_end when done) */
    int32_t where;           /* the stage, or the plant call, that failed */
    int32_t status;          /* its return code or FMI status */
} native_loop;

static double now(void) {
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (double)ts.tv_sec + 1e-9 * (double)ts.tv_nsec;
}

static int plant_get(native_loop *L) {
    native_plant *p = &L->plant;
    double *out = L->bus + p->out_col;
    if (p->fmi_version == 2)
        return ((fmi2GetRealTYPE *)p->get_real)((fmi2Component)p->instance, p->out_vr, (size_t)p->n_out, out);
    return ((fmi3GetFloat64TYPE *)p->get_real)((fmi3Instance)p->instance, p->out_vr, (size_t)p->n_out, out,
                                                (size_t)p->n_out);
}

static int plant_set(native_loop *L) {
    native_plant *p = &L->plant;
    if (p->fmi_version == 2)
        return ((fmi2SetRealTYPE *)p->set_real)((fmi2Component)p->instance, p->in_vr, (size_t)p->n_in, p->in);
    return ((fmi3SetFloat64TYPE *)p->set_real)((fmi3Instance)p->instance, p->in_vr, (size_t)p->n_in, p->in,
                                                (size_t)p->n_in);
}

static int plant_step(native_loop *L, double t) {
    native_plant *p = &L->plant;
    if (p->fmi_version == 2)
        return ((fmi2DoStepTYPE *)p->do_step)((fmi2Component)p->instance, t, L->h, fmi2True);
    return ((fmi3DoStepTYPE *)p->do_step)((fmi3Instance)p->instance, t, L->h, fmi3True, p->event_needed,
                                           p->terminate, p->early_return, p->last_time);
}

static int flagged(const native_check *c, const double *row, int64_t width) {
    if (c->finite) {
        double zero = 0.0; /* 0 * x is 0 for every finite x and NaN otherwise: the Python check's test */
        for (int64_t i = 0; i < width; ++i) zero += 0.0 * row[i];
        if (!(zero == 0.0)) return 1;
    }
    for (int64_t i = 0; i < c->n_upper; ++i)
        if (row[c->upper_cols[i]] > c->upper_limits[i]) return 1;
    for (int64_t i = 0; i < c->n_nonzero; ++i)
        if (row[c->nonzero_cols[i]] != 0.0) return 1;
    return 0;
}

/* Iterations k_begin .. k_last: the last one ends after its check (its plant step is the next call's), and with
   resume the first one starts at its plant step (the previous call ended after its check). Returns NATIVE_DONE
   with L->k = k_last, or where it stopped in L->k, L->where, L->status. */
int native_run(native_loop *L, int64_t k_begin, int64_t k_last, int32_t resume) {
    const int timed = L->part_seconds != NULL;
    double *acc = L->part_seconds;
    const int64_t n = L->n_stages;
    double mark = timed ? now() : 0.0;
#define LAP(slot)                              \
    do {                                       \
        if (timed) {                           \
            double lap_ = now();               \
            acc[(slot)] += lap_ - mark;        \
            mark = lap_;                       \
        }                                      \
    } while (0)

    for (int64_t k = k_begin;; ++k) {
        const double t = L->t0 + (double)k * L->h;
        L->k = k;
        if (!(resume && k == k_begin)) {
            L->bus[0] = t;
            int status = plant_get(L);
            if (status > 1) { /* worse than a warning */
                L->where = PLANT_GET;
                L->status = status;
                return NATIVE_PLANT_FAILED;
            }
            LAP(0);
            for (int64_t s = 0; s < n; ++s) {
                native_stage *st = &L->stages[s];
                for (int64_t i = 0; i < st->n_in; ++i) st->in[i] = L->bus[st->in_cols[i]];
                int rc = st->step(st->state, t);
                if (rc != 0) {
                    L->where = (int32_t)s;
                    L->status = rc;
                    return NATIVE_STAGE_FAILED;
                }
                memcpy(L->bus + st->out_col, st->out, (size_t)st->n_out * sizeof(double));
                LAP(1 + s);
            }
            double *row = L->data + k * L->width;
            memcpy(row, L->bus, (size_t)L->width * sizeof(double));
            int flag = flagged(&L->check, row, L->width);
            LAP(1 + n);
            if (flag) return NATIVE_CHECK_FLAGGED;
        }
        if (k >= k_last) break;
        native_plant *p = &L->plant;
        for (int64_t i = 0; i < p->n_in; ++i) p->in[i] = L->bus[p->in_cols[i]];
        int status = plant_set(L);
        if (status > 1) {
            L->where = PLANT_SET;
            L->status = status;
            return NATIVE_PLANT_FAILED;
        }
        status = plant_step(L, t);
        if (status > 1) {
            L->where = PLANT_STEP;
            L->status = status;
            return NATIVE_PLANT_FAILED;
        }
        LAP(2 + n);
    }
#undef LAP
    return NATIVE_DONE;
}
