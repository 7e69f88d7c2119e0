//@ mpcq_batch.c: the batch and timing driver that compile_shared (mpcq codegen) writes next to a
//@ generated solver (build/mpcq_batch.c) and links into the shared library that CSolver loads.
//@ Plain C, nothing is filled in; only these //@ notes are dropped. It compiles against any
//@ generated mpcq_solver.h in DIR: cc -std=c99 -pedantic -fsyntax-only -I DIR mpcq_batch.c
/* mpcq_batch.c: batch and timing loops over the generated solver (mpcq.deploy.codegen helper). */
#define _POSIX_C_SOURCE 199309L
#include <stddef.h>
#include <time.h>

#include "mpcq_solver.h"

void mpcq_dims(int *out);
const char *mpcq_fingerprint(void);
int mpcq_batch(int count, const double *x, const double *x_ref, const double *reference,
               const signed char *u_prev, const unsigned char *available, signed char *u,
               double *cost, int *status, long long *ns);
#if MPCQ_TIME_VARYING
int mpcq_batch_moving(int count, const double *x, const double *reference, const signed char *u_prev,
                      const double *ad, const double *bd, const double *w, signed char *u,
                      double *cost, int *status, long long *ns);
#endif
#if MPCQ_N_ESTIMATED
void mpcq_observe_batch(int count, double *x_hat, const double *y, const signed char *u, double *x_hats,
                        long long *ns);
#endif

void mpcq_dims(int *out)
{
    out[0] = MPCQ_N_STATES;
    out[1] = MPCQ_N_INPUTS;
    out[2] = MPCQ_N_OUTPUTS;
    out[3] = MPCQ_HORIZON;
    out[4] = MPCQ_HAS_XREF;
    out[5] = MPCQ_NODE_BUDGET;
    out[6] = MPCQ_TIME_VARYING;
    out[7] = MPCQ_N_ESTIMATED;
    out[8] = MPCQ_N_MEASURED;
}

const char *mpcq_fingerprint(void)
{
    return MPCQ_FINGERPRINT;
}

static long long now_ns(void)
{
    struct timespec t;
    clock_gettime(CLOCK_MONOTONIC, &t);
    return (long long)t.tv_sec * 1000000000LL + (long long)t.tv_nsec;
}

/* count solves: with x_ref (mpcq_solve) when reference is NULL, else mpcq_solve_general; ns[i]
 * (when not NULL) is the time of solve i. available: count * N * m bytes or NULL. */
int mpcq_batch(int count, const double *x, const double *x_ref, const double *reference,
               const signed char *u_prev, const unsigned char *available, signed char *u,
               double *cost, int *status, long long *ns)
{
    const int nu = MPCQ_HORIZON * MPCQ_N_INPUTS;
    int i;
    for (i = 0; i < count; i++) {
        const unsigned char *mask = available ? available + (size_t)i * nu : NULL;
        long long t0 = ns ? now_ns() : 0;
        if (reference) {
            status[i] = mpcq_solve_general(x + (size_t)i * MPCQ_N_STATES,
                                           reference + (size_t)i * (MPCQ_HORIZON + 1) * MPCQ_N_OUTPUTS,
                                           u_prev ? u_prev + (size_t)i * MPCQ_N_INPUTS : NULL, mask,
                                           u + (size_t)i * nu, cost + i);
        } else {
#if MPCQ_HAS_XREF
            status[i] = mpcq_solve(x + (size_t)i * MPCQ_N_STATES, x_ref + (size_t)i * MPCQ_N_STATES, mask,
                                   u + (size_t)i * nu, cost + i);
#else
            (void)x_ref;
            return -1;
#endif
        }
        if (ns) {
            ns[i] = now_ns() - t0;
        }
    }
    return 0;
}
#if MPCQ_TIME_VARYING

/* count solves of mpcq_solve_moving, instance i with its own stages (ad, bd, w each count * the
 * per-solve size, or NULL for the scenario's); no masks. ns as for mpcq_batch. */
int mpcq_batch_moving(int count, const double *x, const double *reference, const signed char *u_prev,
                      const double *ad, const double *bd, const double *w, signed char *u,
                      double *cost, int *status, long long *ns)
{
    const int nu = MPCQ_HORIZON * MPCQ_N_INPUTS;
    const size_t na = (size_t)MPCQ_HORIZON * MPCQ_N_STATES * MPCQ_N_STATES;
    const size_t nb = (size_t)MPCQ_HORIZON * MPCQ_N_STATES * MPCQ_N_INPUTS;
    const size_t nw = (size_t)MPCQ_HORIZON * MPCQ_N_STATES;
    int i;
    for (i = 0; i < count; i++) {
        long long t0 = ns ? now_ns() : 0;
        status[i] = mpcq_solve_moving(x + (size_t)i * MPCQ_N_STATES,
                                      reference + (size_t)i * (MPCQ_HORIZON + 1) * MPCQ_N_OUTPUTS,
                                      u_prev ? u_prev + (size_t)i * MPCQ_N_INPUTS : NULL, NULL,
                                      ad ? ad + i * na : NULL, bd ? bd + i * nb : NULL,
                                      w ? w + i * nw : NULL, u + (size_t)i * nu, cost + i);
        if (ns) {
            ns[i] = now_ns() - t0;
        }
    }
    return 0;
}
#endif
#if MPCQ_N_ESTIMATED

/* count steps of the observer alone: mpcq_correct(x_hat, y_i), the corrected estimate into x_hats
 * (count * MPCQ_N_ESTIMATED, or NULL), then mpcq_predict(x_hat, u_i); ns[i] (when not NULL) is the
 * time of step i's pair of calls. x_hat holds the last prior afterwards. */
void mpcq_observe_batch(int count, double *x_hat, const double *y, const signed char *u, double *x_hats,
                        long long *ns)
{
    int i, j;
    for (i = 0; i < count; i++) {
        long long t0 = ns ? now_ns() : 0;
        mpcq_correct(x_hat, y + (size_t)i * MPCQ_N_MEASURED);
        if (x_hats) {
            for (j = 0; j < MPCQ_N_ESTIMATED; j++) {
                x_hats[(size_t)i * MPCQ_N_ESTIMATED + j] = x_hat[j];
            }
        }
        mpcq_predict(x_hat, u + (size_t)i * MPCQ_N_INPUTS);
        if (ns) {
            ns[i] = now_ns() - t0;
        }
    }
}
#endif
