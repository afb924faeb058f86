/* bench/online_driver.c: the timing driver of bench/online_host.py (online host benchmark).
 *
 *     online_driver METHOD INPUT OUTPUT REPEATS
 *
 * INPUT (written by online_host.py, native byte order): int32 N, n_theta, n_z, n_c; then
 * doubles H[n_z][n_z], f[n_z], F[n_z][n_theta], A[n_c][n_z], b[n_c], B[n_c][n_theta] (the
 * mpQP min 1/2 z'Hz + (f + F theta)'z s.t. A z <= b + B theta), theta[N][n_theta],
 * state[N][4] = [x, y, vx, vy] and yaw[N].
 *
 * METHOD is one of empc_solve, empc_step (the generated controller), seq_f32, seq_f64
 * (the sequential search of sequential.c.j2), daqp_quadprog (DAQP set up and solved from
 * scratch per call), daqp_cold (set up once; per call: f and b updated, working set
 * emptied, solved), daqp_warm (set up once; per call: f and b updated, the previous
 * working set kept, solved), daqp_warm_vd (daqp_warm without DAQP's check of the
 * unconstrained optimum, as the Python interface's update()), qp_form (only forming f and
 * b). The DAQP methods form f + F theta and b + B theta inside the timed call, over the
 * nonzeros of F and B only, in DAQP's c_float (double, or float with
 * -DDAQP_SINGLE_PRECISION). The updates of daqp_cold and
 * daqp_warm ask for DAQP's unconstrained check (DAQP_UPDATE_unconstrained, as its one-shot
 * daqp_quadprog does): when no constraint is in the working set and the unconstrained
 * optimum is feasible, the solve ends there.
 *
 * Timing, all by clock_gettime(CLOCK_MONOTONIC): one untimed warm-up pass; REPEATS batched
 * passes (one clock pair around N calls: mean ns per call); REPEATS passes with one clock
 * pair around each call, less the median cost of an empty clock pair. Each pass runs the
 * points in file order (a trajectory for daqp_warm, whose working set is emptied at the
 * start of every pass).
 *
 * OUTPUT: int32 N, n_out, REPEATS, sizeof(c_float); doubles out[N][n_out] (z, or for
 * empc_step accel x, accel y, roll, pitch, thrust), ns[N] (per point: median over the
 * per-call passes), pass_ns[REPEATS] (batched mean per call), overhead_ns; int32
 * status[N] (controller status, region index, or DAQP exitflag) and iterations[N]
 * (DAQP; 0 otherwise).
 */
#define _POSIX_C_SOURCE 199309L

#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#include "api.h"
#include "utils.h"
#include "empc.h"

/* The driver feeds the controller float arrays: examples/paper.toml builds real = float32. */
typedef char empc_real_is_float[sizeof(empc_real_t) == sizeof(float) ? 1 : -1];

int seq_f32_solve(const float theta[EMPC_N_THETA], float z[EMPC_N_Z]);
int seq_f64_solve(const double theta[EMPC_N_THETA], double z[EMPC_N_Z]);

#define MAX_OUT 8

typedef struct {     /* a matrix by rows of nonzeros (CSR) */
    int *start;      /* row r: entries start[r] .. start[r + 1] - 1 */
    int *col;
    c_float *val;
} sparse_t;

typedef struct {
    int n, nt, nz, nc, nref;
    double *H, *f, *F, *A, *b, *B, *theta, *state, *yaw;
    /* float32 inputs of the generated controller and the float sequential search */
    float *theta32, *pos32, *vel32, *yaw32, *ref32;
    /* DAQP data in its own precision */
    c_float *theta_c, *Hc, *fc, *Ac, *bc, *f_theta, *bu, *bl, *x, *lam;
    int *sense;
    sparse_t Fs, Bs;  /* F and B by their nonzeros (the paper: 36 + 28 of 312 entries) */
    DAQPProblem qp;
    DAQPSettings settings;
    DAQPWorkspace *work;
    DAQPResult res;
    /* the last call's outputs */
    float z32[EMPC_N_Z];
    double z64[EMPC_N_Z];
    empc_command_t command;
    empc_state_t ctl;    /* empc_step's state (the paper's spec: the last command only) */
    int status, iterations;
} bench_t;

typedef void (*method_t)(bench_t *b, int i);

static void fail(const char *what)
{
    fprintf(stderr, "online_driver: %s\n", what);
    exit(2);
}

static void *alloc(size_t count, size_t size)
{
    void *p = calloc(count ? count : 1, size);
    if (p == NULL) {
        fail("out of memory");
    }
    return p;
}

static double *read_doubles(FILE *in, size_t count)
{
    double *p = alloc(count, sizeof(double));
    if (fread(p, sizeof(double), count, in) != count) {
        fail("INPUT is truncated");
    }
    return p;
}

static c_float *to_c_float(const double *v, size_t count)
{
    size_t i;
    c_float *p = alloc(count, sizeof(c_float));
    for (i = 0; i < count; ++i) {
        p[i] = (c_float)v[i];
    }
    return p;
}

static double now_ns(void)
{
    struct timespec t;
    clock_gettime(CLOCK_MONOTONIC, &t);
    return (double)t.tv_sec * 1e9 + (double)t.tv_nsec;
}

static int compare(const void *a, const void *b)
{
    double x = *(const double *)a, y = *(const double *)b;
    return (x > y) - (x < y);
}

static double median(double *v, int count)
{
    qsort(v, (size_t)count, sizeof(double), compare);
    return count % 2 ? v[count / 2] : 0.5 * (v[count / 2 - 1] + v[count / 2]);
}

/* ---- the methods ---------------------------------------------------------------------- */
static void m_empc_solve(bench_t *b, int i)
{
    b->status = empc_solve(b->theta32 + (size_t)i * b->nt, b->z32);
}

static void m_empc_step(bench_t *b, int i)
{
    b->status = empc_step(&b->ctl, b->pos32 + 2 * i, b->vel32 + 2 * i, b->yaw32[i],
                          b->ref32 + (size_t)i * b->nref, &b->command);
}

static void m_seq_f32(bench_t *b, int i)
{
    b->status = seq_f32_solve(b->theta32 + (size_t)i * b->nt, b->z32);
}

static void m_seq_f64(bench_t *b, int i)
{
    b->status = seq_f64_solve(b->theta + (size_t)i * b->nt, b->z64);
}

static sparse_t sparse(const double *m, int rows, int cols)
{
    sparse_t s;
    int r, j, count = 0;
    s.start = alloc((size_t)rows + 1, sizeof(int));
    s.col = alloc((size_t)rows * cols, sizeof(int));
    s.val = alloc((size_t)rows * cols, sizeof(c_float));
    for (r = 0; r < rows; ++r) {
        s.start[r] = count;
        for (j = 0; j < cols; ++j) {
            if (m[r * cols + j] != 0.0) {
                s.col[count] = j;
                s.val[count] = (c_float)m[r * cols + j];
                ++count;
            }
        }
    }
    s.start[rows] = count;
    return s;
}

/* out = v + M theta over the nonzeros of M (in c_float). */
static void affine(const sparse_t *m, const c_float *v, const c_float *theta, int rows,
                   c_float *out)
{
    int r, k;
    for (r = 0; r < rows; ++r) {
        c_float s = v[r];
        for (k = m->start[r]; k < m->start[r + 1]; ++k) {
            s += m->val[k] * theta[m->col[k]];
        }
        out[r] = s;
    }
}

/* f(theta) = f + F theta, bupper(theta) = b + B theta. */
static void form_qp(bench_t *b, int i)
{
    const c_float *th = b->theta_c + (size_t)i * b->nt;
    affine(&b->Fs, b->fc, th, b->nz, b->f_theta);
    affine(&b->Bs, b->bc, th, b->nc, b->bu);
}

static void m_daqp_quadprog(bench_t *b, int i)
{
    form_qp(b, i);
    daqp_quadprog(&b->res, &b->qp, &b->settings);
    b->status = b->res.exitflag;
    b->iterations = b->res.iter;
}

static void warm(bench_t *b, int i, int mask)
{
    int flag;
    form_qp(b, i);
    flag = daqp_update_ldp(mask, b->work, &b->qp);
    if (flag < 0) {
        b->status = flag;
        b->iterations = 0;
        return;
    }
    daqp_solve(&b->res, b->work);
    b->status = b->res.exitflag;
    b->iterations = b->res.iter;
}

/* Cold start: the working set emptied, then the same update and solve as warm. */
static void m_daqp_cold(bench_t *b, int i)
{
    daqp_deactivate_constraints(b->work);
    warm(b, i, DAQP_UPDATE_v | DAQP_UPDATE_d | DAQP_UPDATE_unconstrained);
}

static void m_daqp_warm(bench_t *b, int i)
{
    warm(b, i, DAQP_UPDATE_v | DAQP_UPDATE_d | DAQP_UPDATE_unconstrained);
}

static void m_daqp_warm_vd(bench_t *b, int i)
{
    warm(b, i, DAQP_UPDATE_v | DAQP_UPDATE_d);
}

static void m_qp_form(bench_t *b, int i)
{
    form_qp(b, i);
    b->status = 1;
    b->iterations = 0;
}

/* The last call's outputs, as doubles. */
static int outputs(bench_t *b, method_t m, double *out)
{
    int k;
    if (m == m_empc_solve || m == m_seq_f32) {
        for (k = 0; k < b->nz; ++k) out[k] = b->z32[k];
        return b->nz;
    }
    if (m == m_seq_f64) {
        for (k = 0; k < b->nz; ++k) out[k] = b->z64[k];
        return b->nz;
    }
    if (m == m_empc_step) {
        out[0] = b->command.accel[0];
        out[1] = b->command.accel[1];
        out[2] = b->command.roll;
        out[3] = b->command.pitch;
        out[4] = b->command.thrust;
        return 5;
    }
    for (k = 0; k < b->nz; ++k) out[k] = b->status > 0 ? (double)b->x[k] : 0.0;
    return b->nz;
}

static void setup_daqp_bench(bench_t *b)
{
    int r;
    b->Hc = to_c_float(b->H, (size_t)b->nz * b->nz);
    b->fc = to_c_float(b->f, (size_t)b->nz);
    b->Fs = sparse(b->F, b->nz, b->nt);
    b->Ac = to_c_float(b->A, (size_t)b->nc * b->nz);
    b->bc = to_c_float(b->b, (size_t)b->nc);
    b->Bs = sparse(b->B, b->nc, b->nt);
    b->theta_c = to_c_float(b->theta, (size_t)b->n * b->nt);
    b->f_theta = alloc((size_t)b->nz, sizeof(c_float));
    b->bu = alloc((size_t)b->nc, sizeof(c_float));
    b->bl = alloc((size_t)b->nc, sizeof(c_float));
    b->x = alloc((size_t)b->nz, sizeof(c_float));
    b->lam = alloc((size_t)b->nc, sizeof(c_float));
    b->sense = alloc((size_t)b->nc, sizeof(int));
    for (r = 0; r < b->nc; ++r) {
        b->bl[r] = -DAQP_INF;  /* one-sided rows: A z <= b + B theta */
    }
    memset(&b->qp, 0, sizeof(b->qp));
    b->qp.n = b->nz;
    b->qp.m = b->nc;
    b->qp.ms = 0;
    b->qp.H = b->Hc;
    b->qp.f = b->f_theta;
    b->qp.A = b->Ac;
    b->qp.bupper = b->bu;
    b->qp.blower = b->bl;
    b->qp.sense = b->sense;
    daqp_default_settings(&b->settings);
    memset(&b->res, 0, sizeof(b->res));
    b->res.x = b->x;
    b->res.lam = b->lam;
    form_qp(b, 0);
    b->work = alloc(1, sizeof(DAQPWorkspace));
    if (setup_daqp(&b->qp, b->work, NULL) < 0) {
        fail("setup_daqp failed");
    }
}

int main(int argc, char **argv)
{
    bench_t bench;
    bench_t *b = &bench;
    method_t method;
    FILE *in, *out;
    int header[4], i, k, r, repeats, n_out = 0;
    double *samples, *ns, *pass_ns, *values, *column, overhead, buf[MAX_OUT];
    int *status, *iterations;

    if (argc != 5) {
        fail("usage: online_driver METHOD INPUT OUTPUT REPEATS");
    }
    memset(b, 0, sizeof(*b));
    if (!strcmp(argv[1], "empc_solve")) method = m_empc_solve;
    else if (!strcmp(argv[1], "empc_step")) method = m_empc_step;
    else if (!strcmp(argv[1], "seq_f32")) method = m_seq_f32;
    else if (!strcmp(argv[1], "seq_f64")) method = m_seq_f64;
    else if (!strcmp(argv[1], "daqp_quadprog")) method = m_daqp_quadprog;
    else if (!strcmp(argv[1], "daqp_cold")) method = m_daqp_cold;
    else if (!strcmp(argv[1], "daqp_warm")) method = m_daqp_warm;
    else if (!strcmp(argv[1], "daqp_warm_vd")) method = m_daqp_warm_vd;
    else if (!strcmp(argv[1], "qp_form")) method = m_qp_form;
    else fail("unknown METHOD");
    repeats = atoi(argv[4]);
    if (repeats < 1) {
        fail("REPEATS must be >= 1");
    }

    in = fopen(argv[2], "rb");
    if (in == NULL || fread(header, sizeof(int), 4, in) != 4) {
        fail("cannot read INPUT");
    }
    b->n = header[0];
    b->nt = header[1];
    b->nz = header[2];
    b->nc = header[3];
    b->nref = b->nt - 4;
    if (b->n < 1 || b->nt != EMPC_N_THETA || b->nz != EMPC_N_Z || b->nc < 1) {
        fail("INPUT sizes do not match the controller");
    }
    b->H = read_doubles(in, (size_t)b->nz * b->nz);
    b->f = read_doubles(in, (size_t)b->nz);
    b->F = read_doubles(in, (size_t)b->nz * b->nt);
    b->A = read_doubles(in, (size_t)b->nc * b->nz);
    b->b = read_doubles(in, (size_t)b->nc);
    b->B = read_doubles(in, (size_t)b->nc * b->nt);
    b->theta = read_doubles(in, (size_t)b->n * b->nt);
    b->state = read_doubles(in, (size_t)b->n * 4);
    b->yaw = read_doubles(in, (size_t)b->n);
    fclose(in);
    empc_init(&b->ctl);

    b->theta32 = alloc((size_t)b->n * b->nt, sizeof(float));
    b->ref32 = alloc((size_t)b->n * b->nref, sizeof(float));
    b->pos32 = alloc((size_t)b->n * 2, sizeof(float));
    b->vel32 = alloc((size_t)b->n * 2, sizeof(float));
    b->yaw32 = alloc((size_t)b->n, sizeof(float));
    for (i = 0; i < b->n; ++i) {
        for (k = 0; k < b->nt; ++k) b->theta32[(size_t)i * b->nt + k] = (float)b->theta[(size_t)i * b->nt + k];
        for (k = 0; k < b->nref; ++k) b->ref32[(size_t)i * b->nref + k] = (float)b->theta[(size_t)i * b->nt + k];
        for (k = 0; k < 2; ++k) {
            b->pos32[2 * i + k] = (float)b->state[4 * i + k];
            b->vel32[2 * i + k] = (float)b->state[4 * i + 2 + k];
        }
        b->yaw32[i] = (float)b->yaw[i];
    }
    if (method == m_daqp_quadprog || method == m_daqp_cold || method == m_daqp_warm
        || method == m_daqp_warm_vd || method == m_qp_form) {
        setup_daqp_bench(b);
    }

    samples = alloc((size_t)repeats * b->n, sizeof(double));
    ns = alloc((size_t)b->n, sizeof(double));
    pass_ns = alloc((size_t)repeats, sizeof(double));
    column = alloc((size_t)(repeats > 1001 ? repeats : 1001), sizeof(double));
    values = alloc((size_t)b->n * MAX_OUT, sizeof(double));
    status = alloc((size_t)b->n, sizeof(int));
    iterations = alloc((size_t)b->n, sizeof(int));

    /* the cost of an empty clock pair */
    for (k = 0; k < 1001; ++k) {
        double t0 = now_ns();
        double t1 = now_ns();
        column[k] = t1 - t0;
    }
    overhead = median(column, 1001);

    /* warm-up, and the outputs */
    if (method == m_daqp_warm || method == m_daqp_warm_vd) {
        daqp_deactivate_constraints(b->work);
    }
    for (i = 0; i < b->n; ++i) {
        method(b, i);
        n_out = outputs(b, method, buf);
        for (k = 0; k < n_out; ++k) values[(size_t)i * MAX_OUT + k] = buf[k];
        status[i] = b->status;
        iterations[i] = b->iterations;
    }
    /* batched passes */
    for (r = 0; r < repeats; ++r) {
        double t0, t1;
        if (method == m_daqp_warm || method == m_daqp_warm_vd) {
            daqp_deactivate_constraints(b->work);
        }
        t0 = now_ns();
        for (i = 0; i < b->n; ++i) {
            method(b, i);
        }
        t1 = now_ns();
        pass_ns[r] = (t1 - t0) / b->n;
    }
    /* per-call passes */
    for (r = 0; r < repeats; ++r) {
        if (method == m_daqp_warm || method == m_daqp_warm_vd) {
            daqp_deactivate_constraints(b->work);
        }
        for (i = 0; i < b->n; ++i) {
            double t0 = now_ns();
            method(b, i);
            samples[(size_t)r * b->n + i] = now_ns() - t0 - overhead;
        }
    }
    for (i = 0; i < b->n; ++i) {
        for (r = 0; r < repeats; ++r) column[r] = samples[(size_t)r * b->n + i];
        ns[i] = median(column, repeats);
    }

    out = fopen(argv[3], "wb");
    if (out == NULL) {
        fail("cannot write OUTPUT");
    }
    header[0] = b->n;
    header[1] = n_out;
    header[2] = repeats;
    header[3] = (int)sizeof(c_float);
    fwrite(header, sizeof(int), 4, out);
    for (i = 0; i < b->n; ++i) fwrite(values + (size_t)i * MAX_OUT, sizeof(double), (size_t)n_out, out);
    fwrite(ns, sizeof(double), (size_t)b->n, out);
    fwrite(pass_ns, sizeof(double), (size_t)repeats, out);
    fwrite(&overhead, sizeof(double), 1, out);
    fwrite(status, sizeof(int), (size_t)b->n, out);
    fwrite(iterations, sizeof(int), (size_t)b->n, out);
    if (fclose(out) != 0) {
        fail("cannot write OUTPUT");
    }
    return 0;
}
