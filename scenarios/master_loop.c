/*
 * The master's step loop in C: the same FMI calls, in the same order, with the same values as
 * the engine's Python loop (fmu_common/cosim/engine.py over the master's FMI backend), without
 * the Python interpreter between them. The master compiles it on first use (gcc) and calls it
 * through ctypes.PyDLL, so the GIL stays held: the FMUs are Python FMUs, whose calls take it
 * again at once. Without a compiler the master runs the engine's Python loop instead.
 *
 * A program is an array of ops over the master's ctypes value arrays:
 *   CALL          status = fn(comp, vrs, n, values): fmi2Get* or fmi2Set*; worse than
 *                 fmi2Warning stops the loop (the master raises with the op's message)
 *   COPY_REAL     *(double *)dst = *(double *)src
 *   COPY_INT      *(int *)dst = *(int *)src (fmi2Integer, fmi2Boolean)
 *   RING          a connection with n - 1 steps of delay: ring[w] = *src, *dst = oldest
 *   IF_CHANGED    the next n COPY_INT ops and the CALL after them run only when a source
 *                 differs from what was sent last (sent: the int array at ring), or never sent
 *   STEP          status = fmi2DoStep(comp, t, h, fmi2True)
 * and a record list of (src, is_int): one row of doubles per recorded step, into a block of rows.
 */
#include <stddef.h>
#include <stdint.h>
#include <time.h>

enum { CALL = 1, COPY_REAL, COPY_INT, RING, IF_CHANGED, STEP };

typedef int (*vec_fn)(void *comp, const unsigned int *vrs, size_t n, void *values);
typedef int (*step_fn)(void *comp, double t, double h, int no_set_prior_state);

typedef struct {
    int64_t code;
    void *fn;     /* CALL: vec_fn; STEP: step_fn */
    void *comp;   /* CALL, STEP: the fmi2Component */
    void *dst;    /* CALL: the vrs; COPY_*, RING: the destination */
    void *src;    /* CALL: the values; COPY_*, RING: the source */
    void *ring;   /* RING: n doubles; IF_CHANGED: n ints, the values sent last */
    int64_t n;    /* CALL: count; RING: ring length; IF_CHANGED: copies compared */
    int64_t pos;  /* RING: the next slot written; IF_CHANGED: 1 once sent */
} op_t;

typedef struct {
    void *src;
    int64_t is_int;
} rec_t;

#define WARNING 1

static double now(void) {
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (double)ts.tv_sec + 1e-9 * (double)ts.tv_nsec;
}

/* Runs ops[0..n); returns -1, or the index of the op that failed. With step_s, the wall time
   of each STEP op i is added to step_s[i] [s]. */
static int64_t run_ops(op_t *ops, int64_t n, double t, double h, double *step_s) {
    for (int64_t i = 0; i < n; i++) {
        op_t *op = &ops[i];
        switch (op->code) {
        case CALL:
            if (((vec_fn)op->fn)(op->comp, (const unsigned int *)op->dst, (size_t)op->n, op->src) > WARNING) return i;
            break;
        case COPY_REAL:
            *(double *)op->dst = *(const double *)op->src;
            break;
        case COPY_INT:
            *(int *)op->dst = *(const int *)op->src;
            break;
        case RING: {
            double *ring = (double *)op->ring;
            ring[op->pos] = *(const double *)op->src;
            op->pos = (op->pos + 1) % op->n;
            *(double *)op->dst = ring[op->pos]; /* the oldest: written n - 1 steps ago */
            break;
        }
        case IF_CHANGED: {
            int *sent = (int *)op->ring;
            int changed = !op->pos;
            for (int64_t j = 0; j < op->n && !changed; j++)
                changed = *(const int *)ops[i + 1 + j].src != sent[j];
            if (!changed) {
                i += op->n + 1; /* the copies and the call */
                break;
            }
            for (int64_t j = 0; j < op->n; j++)
                sent[j] = *(const int *)ops[i + 1 + j].src;
            op->pos = 1;
            /* the copies and the call run next; the sent values are what they copy, unless
               the call fails, and then the run ends */
            break;
        }
        case STEP: {
            double start = step_s ? now() : 0.0;
            int status = ((step_fn)op->fn)(op->comp, t, h, 1);
            if (step_s) step_s[i] += now() - start;
            if (status > WARNING) return i;
            break;
        }
        default:
            return i;
        }
    }
    return -1;
}

/*
 * Steps k = *k_io .. n_steps of the master's loop: evaluate, record the step into row *row_io
 * of the block (times, rows), transfer, doStep. It pauses when the
 * block holds `block` rows, before that step's transfer (the master checks and keeps the block
 * and calls again with *row_io = 0 and *after_record_io = 1 to go on), after max_steps doSteps
 * (4: the master handles a Ctrl-C between calls), after the last step, or at a failure: 0 done
 * or paused for the block, 1 an evaluate op failed, 2 a transfer op, 3 a doStep (*fail_op its
 * index, *k_io the step). With step_s (or NULL), each component's doStep wall time is added up [s].
 */
int master_loop(op_t *eval, int64_t n_eval, op_t *transfer, int64_t n_transfer, op_t *steps, int64_t n_step_ops,
                const rec_t *rec, int64_t n_rec, double *times, double *rows, int64_t *k_io, int *after_record_io,
                int64_t n_steps, double step, int64_t step_ns, int ns_grid, int64_t *row_io,
                int64_t block, int64_t max_steps, double *step_s, int64_t *fail_op) {
    int64_t row = *row_io, stepped = 0;
    int resume = *after_record_io;
    *after_record_io = 0;
    for (int64_t k = *k_io; k <= n_steps; k++) {
        double t = ns_grid ? (double)(k * step_ns) / 1e9 : (double)k * step;
        if (!resume) {
            int64_t bad = run_ops(eval, n_eval, t, 0.0, NULL);
            if (bad >= 0) {
                *k_io = k, *row_io = row, *fail_op = bad;
                return 1;
            }
            times[row] = t;
            double *r = rows + row * n_rec;
            for (int64_t j = 0; j < n_rec; j++)
                r[j] = rec[j].is_int ? (double)*(const int *)rec[j].src : *(const double *)rec[j].src;
            row++;
            if (row == block) {
                *k_io = k, *row_io = row, *after_record_io = 1;
                return 0;
            }
        }
        resume = 0;
        if (k == n_steps) break;
        int64_t bad = run_ops(transfer, n_transfer, t, 0.0, NULL);
        if (bad >= 0) {
            *k_io = k, *row_io = row, *fail_op = bad;
            return 2;
        }
        double h = ns_grid ? (double)((k + 1) * step_ns) / 1e9 - t : step;
        bad = run_ops(steps, n_step_ops, t, h, step_s);
        if (bad >= 0) {
            *k_io = k, *row_io = row, *fail_op = bad;
            return 3;
        }
        if (++stepped == max_steps) {
            *k_io = k + 1, *row_io = row;
            return 4;
        }
    }
    *k_io = n_steps + 1, *row_io = row;
    return 0;
}
