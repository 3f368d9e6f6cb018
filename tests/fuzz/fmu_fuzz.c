/* Seeded random call-sequence fuzzer for the plant FMU (issue 12).
 *
 * Compiled together with the FMU's own sources (sources/ of the FMU: the
 * generated model, core.c, core_common.c and the FMI 2 or FMI 3 wrapper) and, in CI, with
 * -fsanitize=address,undefined,float-cast-overflow -fno-sanitize-recover=all.
 * -DFUZZ_FMI=2 or 3 selects the API.
 *
 *   fmu_fuzz --seed S --sequences N [--calls M] [--timeout T] [--batch B] [--max-reported F]
 *            [--max-seconds S] [--only K] [--verbose]
 *
 * Sequence k (0 <= k < N) is generated from (S, k) alone: a list of calls with
 * their arguments (valid and invalid value references, NaN / inf / 1e308
 * values, zero, negative, tiny and huge step sizes, corrupted serialized
 * states, null pointers, wrong array sizes, calls in every state). B
 * sequences run in one forked child (LeakSanitizer's check at a child's exit
 * costs ~8 ms), so a crash, a sanitizer report (the child exits non-zero), a
 * leak or a hang (SIGALRM after T seconds per sequence) is caught and the
 * fuzzer goes on; a failing batch is re-run one forked child per sequence to
 * find the failing ones. Sequences share nothing: each ends by freeing its
 * instances, and the FMU has no global state. For each failing
 * sequence the parent removes calls while the failure persists and prints the
 * minimal call list with the status of every call, then the report of its
 * last run (the first F failures only; the others are counted). --max-seconds
 * stops starting new batches after S seconds. The last line is a summary:
 *   fuzz: fmi<V> sequences=<N> calls=<C> failures=<F> seconds=<s>
 * Exit status 0 iff there was no failure.
 */
#define _POSIX_C_SOURCE 200809L
#include <math.h>
#include <signal.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/wait.h>
#include <time.h>
#include <unistd.h>

#include "model_data.h"
#if FUZZ_FMI == 2
#include "fmi2Functions.h"
typedef fmi2Component Inst;
typedef fmi2FMUstate State;
#define VR_LIMIT MODEL_NVARS
#elif FUZZ_FMI == 3
#include "fmi3Functions.h"
typedef fmi3Instance Inst;
typedef fmi3FMUState State;
#define VR_LIMIT (MODEL_NVARS + 1) /* time */
#else
#error "compile with -DFUZZ_FMI=2 or -DFUZZ_FMI=3"
#endif

#define MAX_CALLS 200
#define MAX_SEQUENCE (MAX_CALLS + 8) /* with the prologue */
#define N_INST 2
#define N_SLOTS 3

typedef struct {
    int op;
    int k;     /* which of the N_INST instance slots */
    int valid; /* a lifecycle call of the prologue: valid arguments */
    unsigned long long r; /* private random stream of this call: arguments do not depend on other calls */
} Call;

/* ---- random numbers ---------------------------------------------------------- */

static unsigned long long splitmix(unsigned long long *s) {
    unsigned long long z = (*s += 0x9e3779b97f4a7c15ULL);
    z = (z ^ (z >> 30)) * 0xbf58476d1ce4e5b9ULL;
    z = (z ^ (z >> 27)) * 0x94d049bb133111ebULL;
    return z ^ (z >> 31);
}
static int pick(unsigned long long *s, int n) { return (int)(splitmix(s) % (unsigned long long)n); }
static double uniform(unsigned long long *s) { return (double)(splitmix(s) >> 11) / 9007199254740992.0; }

static double value(unsigned long long *s) {
    static const double pool[] = {0.0, 1.0, -1.0, 0.5, 1e-3, 5e-4, 2.0, 1e-300, -1e-300, 1e308, -1e308,
                                  1e16, -1e16, 0.02, 0.3};
    int n = (int)(sizeof pool / sizeof pool[0]);
    int k = pick(s, n + 4);
    if (k < n) return pool[k];
    if (k == n) return NAN;
    if (k == n + 1) return INFINITY;
    if (k == n + 2) return -INFINITY;
    return 2.0 * uniform(s) - 1.0;
}

static double step_size(unsigned long long *s) {
    /* The largest legal one, 0.05 s, is at most 100 Radau steps of the default solver.h. */
    static const double pool[] = {0.0, -0.01, 1e-300, 1e-12, 1e-4, 1e-3, 1e-3, 0.01, 0.01, 0.01, 0.05,
                                  5e4, 1e16, 1e300, NAN, INFINITY, -INFINITY};
    return pool[pick(s, (int)(sizeof pool / sizeof pool[0]))];
}

static unsigned int vr_any(unsigned long long *s) {
    static const unsigned int bad[] = {VR_LIMIT, VR_LIMIT + 1, 1000, 0x7fffffffu, 0xffffffffu};
    if (pick(s, 10) < 8) return (unsigned int)pick(s, VR_LIMIT);
    return bad[pick(s, 5)];
}

/* ---- harness state -------------------------------------------------------------- */

static int verbose;
static Inst inst[N_INST];
static int inst_me[N_INST];
static double t_now[N_INST];
static State slot[N_INST][N_SLOTS];
static unsigned char *blob;
static size_t blob_len;
static long n_calls_done;

static void trace(const char *fmt, ...) {
    va_list ap;
    if (!verbose) return;
    va_start(ap, fmt);
    vfprintf(stdout, fmt, ap);
    va_end(ap);
    fputc('\n', stdout);
    fflush(stdout);
}

/* Slot j of instance k, or the next one that holds a state. */
static int held(int k, int j) {
    for (int d = 0; d < N_SLOTS; d++) {
        if (slot[k][(j + d) % N_SLOTS]) return (j + d) % N_SLOTS;
    }
    return j;
}

static void forget_instance(int k) {
    inst[k] = NULL;
    for (int j = 0; j < N_SLOTS; j++) slot[k][j] = NULL; /* freed with the instance */
}

/* An array of exactly n doubles on the heap, so that AddressSanitizer sees any access past it. */
static double *doubles(size_t n) { return (double *)calloc(n ? n : 1, sizeof(double)); }
static unsigned int *vrs(size_t n, unsigned long long *s) {
    unsigned int *v = (unsigned int *)calloc(n ? n : 1, sizeof(unsigned int));
    for (size_t i = 0; i < n; i++) v[i] = vr_any(s);
    return v;
}

/* A state buffer that no instance allocated: random or copied bytes, then corrupted. */
static unsigned char foreign[4096];

static void corrupt(unsigned char *b, size_t len, unsigned long long *s) {
    switch (pick(s, 5)) {
    case 0: b[pick(s, (int)len)] ^= (unsigned char)(1 + pick(s, 255)); break;
    case 1: { /* a double field gets a pool value */
        double v = value(s);
        size_t at = 16 + 8 * (size_t)pick(s, (int)((len - 16) / 8));
        memcpy(b + at, &v, sizeof v);
        break;
    }
    case 2: { int phase = pick(s, 3) == 0 ? -1 : (1 << pick(s, 10)); memcpy(b + 8, &phase, sizeof phase); break; }
    case 3: { unsigned int w = (unsigned int)splitmix(s); memcpy(b + 4 * pick(s, 2), &w, sizeof w); break; }
    default: break; /* intact */
    }
}

#if FUZZ_FMI == 2
/* ================================ FMI 2 ============================================ */

static void logger(fmi2ComponentEnvironment env, fmi2String name, fmi2Status status, fmi2String category,
                   fmi2String message, ...) {
    (void)env; (void)name; (void)category;
    if (verbose) printf("    log [%d] %s\n", (int)status, message);
}
static const fmi2CallbackFunctions callbacks = {logger, calloc, free, NULL, NULL};

enum {
    OP_INSTANTIATE, OP_FREE, OP_SETUP, OP_ENTER_INIT, OP_EXIT_INIT, OP_TERMINATE, OP_RESET, OP_SET_REAL,
    OP_GET_REAL, OP_OTHER_TYPES, OP_DO_STEP, OP_GET_STATE, OP_SET_STATE, OP_FREE_STATE, OP_SERIALIZE,
    OP_DESERIALIZE, OP_DIR_DER, OP_ENTER_EVENT, OP_NEW_DISCRETE, OP_ENTER_CONT, OP_COMPLETED, OP_SET_TIME,
    OP_SET_STATES, OP_GET_DER, OP_GET_EI, OP_GET_STATES, OP_GET_NOMINALS, OP_STATUS, OP_CANCEL, OP_IO_DER,
    OP_LOGGING, N_OPS
};
static const char *const op_name[N_OPS] = {"instantiate", "free", "setup", "enter_init", "exit_init",
    "terminate", "reset", "set_real", "get_real", "other_types", "do_step", "get_state", "set_state",
    "free_state", "serialize", "deserialize", "dir_der", "enter_event", "new_discrete", "enter_cont",
    "completed", "set_time", "set_states", "get_der", "get_ei", "get_states", "get_nominals", "status",
    "cancel", "io_der", "logging"};
/* Lifecycle calls are drawn more often, so that sequences get deep. */
static const int weight[N_OPS] = {1, 1, 2, 3, 3, 1, 1, 4, 3, 1, 6, 3, 3, 1, 2, 3, 2, 1, 1, 2, 1, 1, 3, 2, 1, 1, 1,
                                  1, 1, 1, 1};

static void run_call(const Call *call) {
    unsigned long long s = call->r;
    int k = call->k;
    Inst c = inst[k];
    fmi2Status st = fmi2OK;
    switch (call->op) {
    case OP_INSTANTIATE: {
        int type = pick(&s, 10) < 5 ? fmi2CoSimulation : fmi2ModelExchange;
        int bad = call->valid ? -1 : pick(&s, 40);
        if (c) { fmi2FreeInstance(c); forget_instance(k); }
        if (bad == 0) type = 7;
        inst[k] = fmi2Instantiate(bad == 1 ? "" : "fuzz", (fmi2Type)type, bad == 2 ? "{bad}" : MODEL_GUID, NULL,
                                  bad == 3 ? NULL : &callbacks, fmi2False, (fmi2Boolean)pick(&s, 2));
        inst_me[k] = type == fmi2ModelExchange;
        t_now[k] = 0.0;
        trace("i%d = fmi2Instantiate(type %d, bad %d) -> %s", k, type, bad, inst[k] ? "instance" : "NULL");
        return;
    }
    case OP_FREE:
        fmi2FreeInstance(c);
        forget_instance(k);
        trace("fmi2FreeInstance(i%d)", k);
        return;
    case OP_SETUP: {
        double start = (call->valid || pick(&s, 3)) ? 0.0 : value(&s), stop = value(&s);
        int stop_defined = call->valid ? 0 : pick(&s, 2);
        st = fmi2SetupExperiment(c, fmi2False, 0.0, start, stop_defined, stop);
        if (st == fmi2OK) t_now[k] = start;
        trace("fmi2SetupExperiment(i%d, start %.17g, stopDefined %d, stop %.17g) -> %d", k, start, stop_defined, stop, st);
        return;
    }
    case OP_ENTER_INIT: st = fmi2EnterInitializationMode(c); trace("fmi2EnterInitializationMode(i%d) -> %d", k, st); return;
    case OP_EXIT_INIT: st = fmi2ExitInitializationMode(c); trace("fmi2ExitInitializationMode(i%d) -> %d", k, st); return;
    case OP_TERMINATE: st = fmi2Terminate(c); trace("fmi2Terminate(i%d) -> %d", k, st); return;
    case OP_RESET:
        st = fmi2Reset(c);
        if (st == fmi2OK) t_now[k] = 0.0;
        trace("fmi2Reset(i%d) -> %d", k, st);
        return;
    case OP_SET_REAL:
    case OP_GET_REAL: {
        size_t n = (size_t)pick(&s, 4);
        int null = pick(&s, 20);
        unsigned int *v = vrs(n, &s);
        double *x = doubles(n);
        for (size_t i = 0; i < n; i++) x[i] = value(&s);
        if (call->op == OP_SET_REAL)
            st = fmi2SetReal(c, null == 0 ? NULL : v, n, null == 1 ? NULL : x);
        else
            st = fmi2GetReal(c, null == 0 ? NULL : v, n, null == 1 ? NULL : x);
        trace("fmi2%sReal(i%d, n %zu, vr[0] %u, value[0] %.17g, null %d) -> %d", call->op == OP_SET_REAL ? "Set" : "Get",
              k, n, n ? v[0] : 0u, n ? x[0] : 0.0, null < 2 ? null : -1, st);
        free(v);
        free(x);
        return;
    }
    case OP_OTHER_TYPES: {
        size_t n = (size_t)pick(&s, 2);
        unsigned int vr = vr_any(&s);
        fmi2Integer iv = 1;
        fmi2Boolean bv = fmi2True;
        fmi2String sv = "x";
        int which = pick(&s, 6);
        switch (which) {
        case 0: st = fmi2GetInteger(c, &vr, n, &iv); break;
        case 1: st = fmi2GetBoolean(c, &vr, n, &bv); break;
        case 2: st = fmi2GetString(c, &vr, n, &sv); break;
        case 3: st = fmi2SetInteger(c, &vr, n, &iv); break;
        case 4: st = fmi2SetBoolean(c, &vr, n, &bv); break;
        default: st = fmi2SetString(c, &vr, n, &sv); break;
        }
        trace("fmi2{Get,Set}{Integer,Boolean,String}[%d](i%d, n %zu, vr %u) -> %d", which, k, n, vr, st);
        return;
    }
    case OP_DO_STEP: {
        double h = step_size(&s), t = pick(&s, 8) ? t_now[k] : value(&s);
        st = fmi2DoStep(c, t, h, (fmi2Boolean)pick(&s, 2));
        if (st == fmi2OK) t_now[k] = t + h;
        trace("fmi2DoStep(i%d, %.17g, %.17g) -> %d", k, t, h, st);
        return;
    }
    case OP_GET_STATE: {
        int j = pick(&s, N_SLOTS), reuse = pick(&s, 2);
        State fresh = NULL;
        st = fmi2GetFMUstate(c, reuse ? &slot[k][j] : &fresh);
        if (!reuse && st == fmi2OK) slot[k][j] = fresh; /* an older state in the slot is orphaned: FreeInstance frees it */
        trace("fmi2GetFMUstate(i%d, slot %d, reuse %d) -> %d", k, j, reuse, st);
        return;
    }
    case OP_SET_STATE: {
        int from = pick(&s, 5) % 4, j = held(from == 1 ? 1 - k : k, pick(&s, N_SLOTS));
        State p = from < 2 ? slot[from == 0 ? k : 1 - k][j] : from == 2 ? (State)foreign : NULL;
        if (from == 2 && blob) { memcpy(foreign, blob, blob_len < sizeof foreign ? blob_len : sizeof foreign); corrupt(foreign, blob_len, &s); }
        st = fmi2SetFMUstate(c, p);
        trace("fmi2SetFMUstate(i%d, %s slot %d) -> %d", k, from == 0 ? "own" : from == 1 ? "other's" : from == 2 ? "foreign" : "NULL", j, st);
        return;
    }
    case OP_FREE_STATE: {
        int j = pick(&s, N_SLOTS), other = pick(&s, 4) == 0;
        State *p = &slot[other ? 1 - k : k][j];
        st = fmi2FreeFMUstate(c, pick(&s, 10) ? p : NULL);
        trace("fmi2FreeFMUstate(i%d, %s slot %d) -> %d", k, other ? "other's" : "own", j, st);
        return;
    }
    case OP_SERIALIZE: {
        int j = held(k, pick(&s, N_SLOTS));
        size_t size = 0;
        st = fmi2SerializedFMUstateSize(c, slot[k][j], &size);
        if (st == fmi2OK) {
            size_t n = pick(&s, 8) ? size : size / 2;
            free(blob);
            blob = (unsigned char *)malloc(n ? n : 1);
            blob_len = n;
            st = fmi2SerializeFMUstate(c, slot[k][j], (fmi2Byte *)blob, n);
            if (st != fmi2OK) { free(blob); blob = NULL; blob_len = 0; }
        }
        trace("fmi2SerializeFMUstate(i%d, slot %d) -> %d (%zu bytes)", k, j, st, blob_len);
        return;
    }
    case OP_DESERIALIZE: {
        int j = pick(&s, N_SLOTS), reuse = pick(&s, 2);
        unsigned char *b;
        size_t n;
        State fresh = NULL;
        if (!blob) return;
        n = blob_len;
        b = (unsigned char *)malloc(n);
        memcpy(b, blob, n);
        corrupt(b, n, &s);
        if (pick(&s, 10) == 0) n = n - 1 - (size_t)pick(&s, (int)n - 1);
        st = fmi2DeSerializeFMUstate(c, (const fmi2Byte *)b, n, reuse ? &slot[k][j] : &fresh);
        if (!reuse && st == fmi2OK) slot[k][j] = fresh;
        trace("fmi2DeSerializeFMUstate(i%d, slot %d, reuse %d, %zu bytes) -> %d", k, j, reuse, n, st);
        free(b);
        return;
    }
    case OP_DIR_DER: {
        size_t nu = (size_t)pick(&s, 4), nk = (size_t)pick(&s, 4);
        unsigned int *u = vrs(nu, &s), *kn = vrs(nk, &s);
        double *seed = doubles(nk), *sens = doubles(nu);
        for (size_t i = 0; i < nk; i++) seed[i] = value(&s);
        st = fmi2GetDirectionalDerivative(c, u, nu, kn, nk, seed, sens);
        trace("fmi2GetDirectionalDerivative(i%d, %zu unknowns, %zu knowns) -> %d", k, nu, nk, st);
        free(u); free(kn); free(seed); free(sens);
        return;
    }
    case OP_ENTER_EVENT: st = fmi2EnterEventMode(c); trace("fmi2EnterEventMode(i%d) -> %d", k, st); return;
    case OP_NEW_DISCRETE: {
        fmi2EventInfo info;
        st = fmi2NewDiscreteStates(c, pick(&s, 8) ? &info : NULL);
        trace("fmi2NewDiscreteStates(i%d) -> %d", k, st);
        return;
    }
    case OP_ENTER_CONT: st = fmi2EnterContinuousTimeMode(c); trace("fmi2EnterContinuousTimeMode(i%d) -> %d", k, st); return;
    case OP_COMPLETED: {
        fmi2Boolean a, b;
        st = fmi2CompletedIntegratorStep(c, fmi2True, pick(&s, 8) ? &a : NULL, &b);
        trace("fmi2CompletedIntegratorStep(i%d) -> %d", k, st);
        return;
    }
    case OP_SET_TIME: { double t = value(&s); st = fmi2SetTime(c, t); trace("fmi2SetTime(i%d, %.17g) -> %d", k, t, st); return; }
    case OP_SET_STATES:
    case OP_GET_DER:
    case OP_GET_STATES:
    case OP_GET_NOMINALS: {
        size_t n = pick(&s, 6) ? MODEL_NX : (size_t)pick(&s, 2 * MODEL_NX + 1);
        double *x = doubles(n);
        int null = pick(&s, 15) == 0;
        const char *name = "";
        if (call->op == OP_SET_STATES) {
            fmi2Status g = fmi2GetContinuousStates(c, x, n); /* near the current states, mostly */
            int near = g == fmi2OK && pick(&s, 4); /* near the current states, or pool values */
            for (size_t i = 0; i < n; i++) x[i] = near ? x[i] + 1e-3 * (2.0 * uniform(&s) - 1.0) : value(&s);
            st = fmi2SetContinuousStates(c, null ? NULL : x, n);
            name = "fmi2SetContinuousStates";
        } else if (call->op == OP_GET_DER) {
            st = fmi2GetDerivatives(c, null ? NULL : x, n);
            name = "fmi2GetDerivatives";
        } else if (call->op == OP_GET_STATES) {
            st = fmi2GetContinuousStates(c, null ? NULL : x, n);
            name = "fmi2GetContinuousStates";
        } else {
            st = fmi2GetNominalsOfContinuousStates(c, null ? NULL : x, n);
            name = "fmi2GetNominalsOfContinuousStates";
        }
        trace("%s(i%d, n %zu, null %d) -> %d", name, k, n, null, st);
        free(x);
        return;
    }
    case OP_GET_EI: {
        size_t n = (size_t)pick(&s, 2);
        double *x = doubles(n);
        st = fmi2GetEventIndicators(c, x, n);
        trace("fmi2GetEventIndicators(i%d, n %zu) -> %d", k, n, st);
        free(x);
        return;
    }
    case OP_STATUS: {
        fmi2StatusKind kind = (fmi2StatusKind)pick(&s, 5);
        fmi2Status sv;
        fmi2Real rv;
        fmi2Integer iv;
        fmi2Boolean bv;
        fmi2String strv;
        int which = pick(&s, 5), null = pick(&s, 10) == 0;
        switch (which) {
        case 0: st = fmi2GetStatus(c, kind, null ? NULL : &sv); break;
        case 1: st = fmi2GetRealStatus(c, kind, null ? NULL : &rv); break;
        case 2: st = fmi2GetIntegerStatus(c, kind, null ? NULL : &iv); break;
        case 3: st = fmi2GetBooleanStatus(c, kind, null ? NULL : &bv); break;
        default: st = fmi2GetStringStatus(c, kind, null ? NULL : &strv); break;
        }
        trace("fmi2Get*Status[%d](i%d, kind %d, null %d) -> %d", which, k, (int)kind, null, st);
        return;
    }
    case OP_CANCEL: st = fmi2CancelStep(c); trace("fmi2CancelStep(i%d) -> %d", k, st); return;
    case OP_IO_DER: {
        unsigned int vr = vr_any(&s);
        fmi2Integer order = 1;
        fmi2Real v = value(&s);
        size_t n = (size_t)pick(&s, 2);
        st = pick(&s, 2) ? fmi2SetRealInputDerivatives(c, &vr, n, &order, &v)
                         : fmi2GetRealOutputDerivatives(c, &vr, n, &order, &v);
        trace("fmi2{Set,Get}Real{Input,Output}Derivatives(i%d, n %zu) -> %d", k, n, st);
        return;
    }
    case OP_LOGGING: {
        fmi2String cats[] = {"logStatusError", NULL};
        size_t n = (size_t)pick(&s, 3);
        st = fmi2SetDebugLogging(c, (fmi2Boolean)pick(&s, 2), n, pick(&s, 8) ? cats : NULL);
        trace("fmi2SetDebugLogging(i%d, n %zu) -> %d", k, n, st);
        return;
    }
    default: return;
    }
}

#define PROLOGUE_MAX 5
static const int prologue[PROLOGUE_MAX] = {OP_INSTANTIATE, OP_SETUP, OP_ENTER_INIT, OP_EXIT_INIT, OP_ENTER_CONT};

static void free_all(void) {
    for (int k = 0; k < N_INST; k++) {
        if (inst[k]) fmi2FreeInstance(inst[k]);
        forget_instance(k);
    }
}

#else
/* ================================ FMI 3 ============================================ */

static void log_message(fmi3InstanceEnvironment env, fmi3Status status, fmi3String category, fmi3String message) {
    (void)env; (void)category;
    if (verbose) printf("    log [%d] %s\n", (int)status, message);
}

enum {
    OP_INSTANTIATE, OP_FREE, OP_ENTER_INIT, OP_EXIT_INIT, OP_ENTER_EVENT, OP_ENTER_STEP, OP_TERMINATE, OP_RESET,
    OP_SET_F64, OP_GET_F64, OP_OTHER_TYPES, OP_DO_STEP, OP_UPDATE_DISCRETE, OP_GET_STATE, OP_SET_STATE,
    OP_FREE_STATE, OP_SERIALIZE, OP_DESERIALIZE, OP_DIR_DER, OP_ADJ_DER, OP_ENTER_CONT, OP_COMPLETED, OP_SET_TIME,
    OP_SET_STATES, OP_GET_DER, OP_GET_EI, OP_GET_STATES, OP_GET_NOMINALS, OP_COUNTS, OP_CONFIG, OP_MISC,
    OP_LOGGING, N_OPS
};
static const char *const op_name[N_OPS] = {"instantiate", "free", "enter_init", "exit_init", "enter_event",
    "enter_step", "terminate", "reset", "set_f64", "get_f64", "other_types", "do_step", "update_discrete",
    "get_state", "set_state", "free_state", "serialize", "deserialize", "dir_der", "adj_der", "enter_cont",
    "completed", "set_time", "set_states", "get_der", "get_ei", "get_states", "get_nominals", "counts",
    "config", "misc", "logging"};
static const int weight[N_OPS] = {1, 1, 3, 3, 1, 1, 1, 1, 4, 3, 1, 6, 1, 3, 3, 1, 2, 3, 2, 1, 2, 1, 1, 3, 2, 1, 1,
                                  1, 1, 1, 1, 1};

static void run_call(const Call *call) {
    unsigned long long s = call->r;
    int k = call->k;
    Inst c = inst[k];
    fmi3Status st = fmi3OK;
    switch (call->op) {
    case OP_INSTANTIATE: {
        int me = pick(&s, 10) < 5, bad = call->valid ? -1 : pick(&s, 40), event_mode = pick(&s, 4) == 0;
        fmi3ValueReference required = 0;
        if (c) { fmi3FreeInstance(c); forget_instance(k); }
        if (bad == 0) {
            inst[k] = fmi3InstantiateScheduledExecution("fuzz", MODEL_GUID, NULL, fmi3False, fmi3False, NULL,
                                                        log_message, NULL, NULL, NULL);
        } else if (me) {
            inst[k] = fmi3InstantiateModelExchange(bad == 1 ? "" : "fuzz", bad == 2 ? "{bad}" : MODEL_GUID, NULL,
                                                   fmi3False, (fmi3Boolean)pick(&s, 2), NULL,
                                                   bad == 3 ? NULL : log_message);
        } else {
            inst[k] = fmi3InstantiateCoSimulation(bad == 1 ? NULL : "fuzz", bad == 2 ? "{bad}" : MODEL_GUID, NULL,
                                                  fmi3False, (fmi3Boolean)pick(&s, 2), (fmi3Boolean)event_mode,
                                                  fmi3False, &required, bad == 4 ? 1 : 0, NULL,
                                                  bad == 3 ? NULL : log_message, NULL);
        }
        inst_me[k] = me;
        t_now[k] = 0.0;
        trace("i%d = fmi3Instantiate%s(bad %d, eventModeUsed %d) -> %s", k, me ? "ModelExchange" : "CoSimulation",
              bad, event_mode, inst[k] ? "instance" : "NULL");
        return;
    }
    case OP_FREE: fmi3FreeInstance(c); forget_instance(k); trace("fmi3FreeInstance(i%d)", k); return;
    case OP_ENTER_INIT: {
        double start = (call->valid || pick(&s, 3)) ? 0.0 : value(&s), stop = value(&s);
        int stop_defined = call->valid ? 0 : pick(&s, 2);
        st = fmi3EnterInitializationMode(c, fmi3False, 0.0, start, (fmi3Boolean)stop_defined, stop);
        if (st == fmi3OK) t_now[k] = start;
        trace("fmi3EnterInitializationMode(i%d, start %.17g, stopDefined %d, stop %.17g) -> %d", k, start, stop_defined,
              stop, st);
        return;
    }
    case OP_EXIT_INIT: st = fmi3ExitInitializationMode(c); trace("fmi3ExitInitializationMode(i%d) -> %d", k, st); return;
    case OP_ENTER_EVENT: st = fmi3EnterEventMode(c); trace("fmi3EnterEventMode(i%d) -> %d", k, st); return;
    case OP_ENTER_STEP: st = fmi3EnterStepMode(c); trace("fmi3EnterStepMode(i%d) -> %d", k, st); return;
    case OP_TERMINATE: st = fmi3Terminate(c); trace("fmi3Terminate(i%d) -> %d", k, st); return;
    case OP_RESET:
        st = fmi3Reset(c);
        if (st == fmi3OK) t_now[k] = 0.0;
        trace("fmi3Reset(i%d) -> %d", k, st);
        return;
    case OP_SET_F64:
    case OP_GET_F64: {
        size_t n = (size_t)pick(&s, 4), nv = pick(&s, 10) ? n : (size_t)pick(&s, 5);
        int null = pick(&s, 20);
        unsigned int *v = vrs(n, &s);
        double *x = doubles(nv);
        for (size_t i = 0; i < nv; i++) x[i] = value(&s);
        if (call->op == OP_SET_F64)
            st = fmi3SetFloat64(c, null == 0 ? NULL : v, n, null == 1 ? NULL : x, nv);
        else
            st = fmi3GetFloat64(c, null == 0 ? NULL : v, n, null == 1 ? NULL : x, nv);
        trace("fmi3%sFloat64(i%d, n %zu, nValues %zu, vr[0] %u, value[0] %.17g, null %d) -> %d",
              call->op == OP_SET_F64 ? "Set" : "Get", k, n, nv, n ? v[0] : 0u, nv ? x[0] : 0.0, null < 2 ? null : -1, st);
        free(v);
        free(x);
        return;
    }
    case OP_OTHER_TYPES: {
        size_t n = (size_t)pick(&s, 2), size = 1;
        unsigned int vr = vr_any(&s);
        fmi3Int32 iv = 1;
        fmi3Boolean bv = fmi3True;
        fmi3String sv = "x";
        fmi3Binary binv = (fmi3Binary) "x";
        fmi3Clock cv = fmi3False;
        int which = pick(&s, 9);
        switch (which) {
        case 0: st = fmi3GetInt32(c, &vr, n, &iv, n); break;
        case 1: st = fmi3GetBoolean(c, &vr, n, &bv, n); break;
        case 2: st = fmi3GetString(c, &vr, n, &sv, n); break;
        case 3: st = fmi3SetInt32(c, &vr, n, &iv, n); break;
        case 4: st = fmi3SetBoolean(c, &vr, n, &bv, n); break;
        case 5: st = fmi3GetBinary(c, &vr, n, pick(&s, 2) ? &size : NULL, &binv, n); break;
        case 6: st = fmi3SetBinary(c, &vr, n, pick(&s, 2) ? &size : NULL, &binv, n); break;
        case 7: st = fmi3GetClock(c, &vr, n, &cv); break;
        default: st = fmi3SetString(c, &vr, n, &sv, n); break;
        }
        trace("fmi3{Get,Set}{Int32,Boolean,String,Binary,Clock}[%d](i%d, n %zu, vr %u) -> %d", which, k, n, vr, st);
        return;
    }
    case OP_DO_STEP: {
        double h = step_size(&s), t = pick(&s, 8) ? t_now[k] : value(&s), last = 0.0;
        fmi3Boolean ev, term, early;
        int null = pick(&s, 20) == 0;
        st = fmi3DoStep(c, t, h, (fmi3Boolean)pick(&s, 2), &ev, &term, null ? NULL : &early, &last);
        if (st == fmi3OK) t_now[k] = t + h;
        trace("fmi3DoStep(i%d, %.17g, %.17g, null %d) -> %d", k, t, h, null, st);
        return;
    }
    case OP_UPDATE_DISCRETE: {
        fmi3Boolean a, b, d, e, f;
        fmi3Float64 next;
        st = fmi3UpdateDiscreteStates(c, &a, &b, &d, &e, pick(&s, 8) ? &f : NULL, &next);
        trace("fmi3UpdateDiscreteStates(i%d) -> %d", k, st);
        return;
    }
    case OP_GET_STATE: {
        int j = pick(&s, N_SLOTS), reuse = pick(&s, 2);
        State fresh = NULL;
        st = fmi3GetFMUState(c, reuse ? &slot[k][j] : &fresh);
        if (!reuse && st == fmi3OK) slot[k][j] = fresh; /* an older state in the slot is orphaned: FreeInstance frees it */
        trace("fmi3GetFMUState(i%d, slot %d, reuse %d) -> %d", k, j, reuse, st);
        return;
    }
    case OP_SET_STATE: {
        int from = pick(&s, 5) % 4, j = held(from == 1 ? 1 - k : k, pick(&s, N_SLOTS));
        State p = from < 2 ? slot[from == 0 ? k : 1 - k][j] : from == 2 ? (State)foreign : NULL;
        if (from == 2 && blob) { memcpy(foreign, blob, blob_len < sizeof foreign ? blob_len : sizeof foreign); corrupt(foreign, blob_len, &s); }
        st = fmi3SetFMUState(c, p);
        trace("fmi3SetFMUState(i%d, %s slot %d) -> %d", k, from == 0 ? "own" : from == 1 ? "other's" : from == 2 ? "foreign" : "NULL", j, st);
        return;
    }
    case OP_FREE_STATE: {
        int j = pick(&s, N_SLOTS), other = pick(&s, 4) == 0;
        State *p = &slot[other ? 1 - k : k][j];
        st = fmi3FreeFMUState(c, pick(&s, 10) ? p : NULL);
        trace("fmi3FreeFMUState(i%d, %s slot %d) -> %d", k, other ? "other's" : "own", j, st);
        return;
    }
    case OP_SERIALIZE: {
        int j = held(k, pick(&s, N_SLOTS));
        size_t size = 0;
        st = fmi3SerializedFMUStateSize(c, slot[k][j], &size);
        if (st == fmi3OK) {
            size_t n = pick(&s, 8) ? size : size / 2;
            free(blob);
            blob = (unsigned char *)malloc(n ? n : 1);
            blob_len = n;
            st = fmi3SerializeFMUState(c, slot[k][j], (fmi3Byte *)blob, n);
            if (st != fmi3OK) { free(blob); blob = NULL; blob_len = 0; }
        }
        trace("fmi3SerializeFMUState(i%d, slot %d) -> %d (%zu bytes)", k, j, st, blob_len);
        return;
    }
    case OP_DESERIALIZE: {
        int j = pick(&s, N_SLOTS), reuse = pick(&s, 2);
        unsigned char *b;
        size_t n;
        State fresh = NULL;
        if (!blob) return;
        n = blob_len;
        b = (unsigned char *)malloc(n);
        memcpy(b, blob, n);
        corrupt(b, n, &s);
        if (pick(&s, 10) == 0) n = n - 1 - (size_t)pick(&s, (int)n - 1);
        st = fmi3DeserializeFMUState(c, (const fmi3Byte *)b, n, reuse ? &slot[k][j] : &fresh);
        if (!reuse && st == fmi3OK) slot[k][j] = fresh;
        trace("fmi3DeserializeFMUState(i%d, slot %d, reuse %d, %zu bytes) -> %d", k, j, reuse, n, st);
        free(b);
        return;
    }
    case OP_DIR_DER:
    case OP_ADJ_DER: {
        size_t nu = (size_t)pick(&s, 4), nk = (size_t)pick(&s, 4), wrong = pick(&s, 10) == 0;
        unsigned int *u = vrs(nu, &s), *kn = vrs(nk, &s);
        int adj = call->op == OP_ADJ_DER;
        size_t nseed = (adj ? nu : nk) + wrong, nsens = adj ? nk : nu;
        double *seed = doubles(nseed), *sens = doubles(nsens);
        for (size_t i = 0; i < nseed; i++) seed[i] = value(&s);
        if (adj)
            st = fmi3GetAdjointDerivative(c, u, nu, kn, nk, seed, nseed, sens, nsens);
        else
            st = fmi3GetDirectionalDerivative(c, u, nu, kn, nk, seed, nseed, sens, nsens);
        trace("fmi3Get%sDerivative(i%d, %zu unknowns, %zu knowns, nSeed %zu) -> %d", adj ? "Adjoint" : "Directional", k,
              nu, nk, nseed, st);
        free(u); free(kn); free(seed); free(sens);
        return;
    }
    case OP_ENTER_CONT: st = fmi3EnterContinuousTimeMode(c); trace("fmi3EnterContinuousTimeMode(i%d) -> %d", k, st); return;
    case OP_COMPLETED: {
        fmi3Boolean a, b;
        st = fmi3CompletedIntegratorStep(c, fmi3True, pick(&s, 8) ? &a : NULL, &b);
        trace("fmi3CompletedIntegratorStep(i%d) -> %d", k, st);
        return;
    }
    case OP_SET_TIME: { double t = value(&s); st = fmi3SetTime(c, t); trace("fmi3SetTime(i%d, %.17g) -> %d", k, t, st); return; }
    case OP_SET_STATES:
    case OP_GET_DER:
    case OP_GET_STATES:
    case OP_GET_NOMINALS: {
        size_t n = pick(&s, 6) ? MODEL_NX : (size_t)pick(&s, 2 * MODEL_NX + 1);
        double *x = doubles(n);
        int null = pick(&s, 15) == 0;
        const char *name = "";
        if (call->op == OP_SET_STATES) {
            fmi3Status g = fmi3GetContinuousStates(c, x, n);
            int near = g == fmi3OK && pick(&s, 4);
            for (size_t i = 0; i < n; i++) x[i] = near ? x[i] + 1e-3 * (2.0 * uniform(&s) - 1.0) : value(&s);
            st = fmi3SetContinuousStates(c, null ? NULL : x, n);
            name = "fmi3SetContinuousStates";
        } else if (call->op == OP_GET_DER) {
            st = fmi3GetContinuousStateDerivatives(c, null ? NULL : x, n);
            name = "fmi3GetContinuousStateDerivatives";
        } else if (call->op == OP_GET_STATES) {
            st = fmi3GetContinuousStates(c, null ? NULL : x, n);
            name = "fmi3GetContinuousStates";
        } else {
            st = fmi3GetNominalsOfContinuousStates(c, null ? NULL : x, n);
            name = "fmi3GetNominalsOfContinuousStates";
        }
        trace("%s(i%d, n %zu, null %d) -> %d", name, k, n, null, st);
        free(x);
        return;
    }
    case OP_GET_EI: {
        size_t n = (size_t)pick(&s, 2);
        double *x = doubles(n);
        st = fmi3GetEventIndicators(c, x, n);
        trace("fmi3GetEventIndicators(i%d, n %zu) -> %d", k, n, st);
        free(x);
        return;
    }
    case OP_COUNTS: {
        size_t n;
        int null = pick(&s, 5) == 0;
        st = pick(&s, 2) ? fmi3GetNumberOfContinuousStates(c, null ? NULL : &n)
                         : fmi3GetNumberOfEventIndicators(c, null ? NULL : &n);
        trace("fmi3GetNumberOf{ContinuousStates,EventIndicators}(i%d, null %d) -> %d", k, null, st);
        return;
    }
    case OP_CONFIG:
        st = pick(&s, 2) ? fmi3EnterConfigurationMode(c) : fmi3ExitConfigurationMode(c);
        trace("fmi3{Enter,Exit}ConfigurationMode(i%d) -> %d", k, st);
        return;
    case OP_MISC: {
        int which = pick(&s, 5);
        size_t n = 0;
        fmi3Int32 order = 1;
        fmi3Float64 v = 0.0;
        fmi3ValueReference vr = vr_any(&s);
        switch (which) {
        case 0: st = fmi3EvaluateDiscreteStates(c); break;
        case 1: st = fmi3GetNumberOfVariableDependencies(c, vr, pick(&s, 2) ? &n : NULL); break;
        case 2: st = fmi3GetOutputDerivatives(c, &vr, (size_t)pick(&s, 2), &order, &v, 1); break;
        case 3: st = fmi3ActivateModelPartition(c, vr, 0.0); break;
        default: st = fmi3GetVariableDependencies(c, vr, NULL, NULL, NULL, NULL, 0); break;
        }
        trace("fmi3 misc[%d](i%d, vr %u) -> %d", which, k, vr, st);
        return;
    }
    case OP_LOGGING: {
        fmi3String cats[] = {"logStatusError", "logNoSuchCategory", NULL};
        size_t n = (size_t)pick(&s, 4);
        st = fmi3SetDebugLogging(c, (fmi3Boolean)pick(&s, 2), n, pick(&s, 8) ? cats : NULL);
        trace("fmi3SetDebugLogging(i%d, n %zu) -> %d", k, n, st);
        return;
    }
    default: return;
    }
}

#define PROLOGUE_MAX 4
static const int prologue[PROLOGUE_MAX] = {OP_INSTANTIATE, OP_ENTER_INIT, OP_EXIT_INIT, OP_ENTER_CONT};

static void free_all(void) {
    for (int k = 0; k < N_INST; k++) {
        if (inst[k]) fmi3FreeInstance(inst[k]);
        forget_instance(k);
    }
}
#endif

/* ---- sequences, isolation, minimization ------------------------------------------- */

/* The calls of sequence `index`; returns their number. */
static int generate(unsigned long long seed, long index, int max_calls, Call *calls) {
    unsigned long long t = seed * 0xd1b54a32d192ed03ULL + (unsigned long long)index, s = splitmix(&t);
    /* hashed: the streams of two sequences do not overlap */
    int total = 0, n = 1 + pick(&s, max_calls);
    int m = 0;
    for (int i = 0; i < N_OPS; i++) total += weight[i];
    /* Mostly a prologue first: instance 0 (and sometimes 1) instantiated and taken some way through
     * initialization with valid arguments, so that the random calls reach every state. */
    for (int k = 0; k < N_INST; k++) {
        int depth = k == 0 ? (pick(&s, 5) < 3 ? PROLOGUE_MAX : pick(&s, PROLOGUE_MAX))
                           : (pick(&s, 3) == 0 ? 1 + pick(&s, PROLOGUE_MAX) : 0);
        for (int d = 0; d < depth; d++) {
            calls[m].op = prologue[d];
            calls[m].k = k;
            calls[m].valid = 1;
            calls[m].r = splitmix(&s);
            m++;
        }
    }
    for (int i = 0; i < n; i++) {
        int w = pick(&s, total), op = 0;
        while (w >= weight[op]) w -= weight[op++];
        calls[m].op = op;
        calls[m].k = pick(&s, 4) == 0 ? 1 : 0;
        calls[m].valid = 0;
        calls[m].r = splitmix(&s);
        m++;
    }
    return m;
}

static void run_sequence(const Call *calls, int n) {
    for (int i = 0; i < n; i++) {
        if (verbose) { /* before the call: a crash still shows it */
            printf("> %s on i%d\n", op_name[calls[i].op], calls[i].k);
            fflush(stdout);
        }
        run_call(&calls[i]);
        n_calls_done++;
    }
    free_all();
    free(blob);
    blob = NULL;
    blob_len = 0;
}

typedef enum { RUN_OK = 0, RUN_FAILED, RUN_HUNG } RunResult;

/* Runs the calls in a forked child; quiet: the child's output goes to /dev/null. */
static RunResult run_isolated(const Call *calls, int n, int timeout, int quiet, int *code) {
    pid_t pid;
    int status;
    fflush(stdout);
    fflush(stderr);
    pid = fork();
    if (pid < 0) { perror("fork"); exit(2); }
    if (pid == 0) {
        if (quiet) {
            FILE *null = freopen("/dev/null", "w", stderr);
            (void)null;
            null = freopen("/dev/null", "w", stdout);
            (void)null;
        }
        alarm((unsigned)timeout); /* default action: terminate, reported as a hang */
        run_sequence(calls, n);
        exit(0); /* LeakSanitizer checks here */
    }
    if (waitpid(pid, &status, 0) < 0) { perror("waitpid"); exit(2); }
    *code = status;
    if (WIFSIGNALED(status) && WTERMSIG(status) == SIGALRM) return RUN_HUNG;
    if (WIFEXITED(status) && WEXITSTATUS(status) == 0) return RUN_OK;
    return RUN_FAILED;
}

/* Sequences first..last-1 one after the other in one forked child (one leak check at its exit). */
static RunResult run_batch(unsigned long long seed, long first, long last, int max_calls, int timeout, int quiet,
                           int *code) {
    pid_t pid;
    int status;
    fflush(stdout);
    fflush(stderr);
    pid = fork();
    if (pid < 0) { perror("fork"); exit(2); }
    if (pid == 0) {
        if (quiet) {
            FILE *null = freopen("/dev/null", "w", stderr);
            (void)null;
            null = freopen("/dev/null", "w", stdout);
            (void)null;
        }
        alarm((unsigned)timeout);
        for (long k = first; k < last; k++) {
            Call calls[MAX_SEQUENCE];
            int n = generate(seed, k, max_calls, calls);
            if (verbose) printf("-- sequence %ld\n", k);
            run_sequence(calls, n);
        }
        exit(0);
    }
    if (waitpid(pid, &status, 0) < 0) { perror("waitpid"); exit(2); }
    *code = status;
    if (WIFSIGNALED(status) && WTERMSIG(status) == SIGALRM) return RUN_HUNG;
    if (WIFEXITED(status) && WEXITSTATUS(status) == 0) return RUN_OK;
    return RUN_FAILED;
}

static void describe(RunResult r, int code) {
    if (r == RUN_HUNG) printf("hang (no return within the timeout)");
    else if (WIFSIGNALED(code)) printf("crash (signal %d)", WTERMSIG(code));
    else printf("exit status %d (sanitizer report, leak or abort)", WEXITSTATUS(code));
}

/* Drops calls while the sequence still fails the same way; returns the new length. */
static int minimize(Call *calls, int n, RunResult kind, int timeout) {
    Call trial[MAX_SEQUENCE];
    int code;
    for (int pass = 0; pass < 2; pass++) {
        for (int i = n - 1; i >= 0 && n > 1; i--) {
            int m = 0;
            for (int j = 0; j < n; j++) if (j != i) trial[m++] = calls[j];
            if (run_isolated(trial, m, timeout, 1, &code) == kind) {
                memcpy(calls, trial, (size_t)m * sizeof(Call));
                n = m;
            }
        }
    }
    return n;
}

static double now(void) {
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (double)ts.tv_sec + 1e-9 * (double)ts.tv_nsec;
}

int main(int argc, char **argv) {
    unsigned long long seed = 1;
    long sequences = 100, only = -1, failures = 0, calls_total = 0, batch = 25, max_reported = 5, done = 0;
    double max_seconds = 0.0;
    int max_calls = 40, timeout = 20;
    double started = now();
    for (int i = 1; i < argc; i++) {
        const char *a = argv[i];
        const char *v = i + 1 < argc ? argv[i + 1] : NULL;
        if (!strcmp(a, "--verbose")) { verbose = 1; continue; }
        if (!v) { fprintf(stderr, "%s: expected a value\n", a); return 2; }
        if (!strcmp(a, "--seed")) seed = strtoull(v, NULL, 10);
        else if (!strcmp(a, "--sequences")) sequences = strtol(v, NULL, 10);
        else if (!strcmp(a, "--calls")) max_calls = atoi(v);
        else if (!strcmp(a, "--timeout")) timeout = atoi(v);
        else if (!strcmp(a, "--only")) only = strtol(v, NULL, 10);
        else if (!strcmp(a, "--batch")) batch = strtol(v, NULL, 10);
        else if (!strcmp(a, "--max-reported")) max_reported = strtol(v, NULL, 10);
        else if (!strcmp(a, "--max-seconds")) max_seconds = strtod(v, NULL);
        else { fprintf(stderr, "unknown option %s (expected --seed, --sequences, --calls, --timeout, --batch, --max-reported, --max-seconds, --only, --verbose)\n", a); return 2; }
        i++;
    }
    if (max_calls < 1 || max_calls > MAX_CALLS || sequences < 0 || timeout < 1 || batch < 1) {
        fprintf(stderr, "expected 1 <= --calls <= %d, --sequences >= 0, --timeout >= 1, --batch >= 1\n", MAX_CALLS);
        return 2;
    }
    for (long first = only >= 0 ? only : 0; first < (only >= 0 ? only + 1 : sequences); first += batch) {
        long last = only >= 0 ? only + 1 : (first + batch < sequences ? first + batch : sequences);
        int code;
        RunResult r;
        if (max_seconds > 0.0 && now() - started > max_seconds) {
            printf("stopped after %.1f s (--max-seconds)\n", now() - started);
            break;
        }
        done = last;
        for (long k = first; k < last; k++) {
            Call counted[MAX_SEQUENCE];
            calls_total += generate(seed, k, max_calls, counted);
        }
        r = run_batch(seed, first, last, max_calls, timeout * (int)(last - first), !verbose, &code);
        if (r == RUN_OK) continue;
        for (long k = first; k < last; k++) { /* which one? each alone */
            Call calls[MAX_SEQUENCE];
            int n = generate(seed, k, max_calls, calls);
            r = run_isolated(calls, n, timeout, 1, &code);
            if (r == RUN_OK) continue;
            failures++;
            printf("FAILURE in sequence %ld (seed %llu): ", k, seed);
            describe(r, code);
            printf("\n  replay the whole sequence: fmu_fuzz --seed %llu --only %ld --verbose\n", seed, k);
            if (failures > max_reported) continue; /* counted, not minimized */
            n = minimize(calls, n, r, timeout);
            printf("  minimal reproducer (%d calls; status after each):\n", n);
            verbose = 1;
            r = run_isolated(calls, n, timeout, 0, &code);
            verbose = 0;
            printf("  -> ");
            describe(r, code);
            printf("\n");
        }
    }
    printf("fuzz: fmi%d sequences=%ld calls=%ld failures=%ld seconds=%.2f\n", FUZZ_FMI,
           only >= 0 ? 1L : done, calls_total, failures, now() - started);
    return failures ? 1 : 0;
}
