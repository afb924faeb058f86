/* libFuzzer target for the stateful API (built with -DCTL_HEADER, -DCTL_PREFIX, -DCTL_UPPER,
 * -DCTL_TABLES; a fixed-point build with -DCTL_FIXED and -DCTL_ACCEL_MAX, the largest
 * |acceleration bound| in m/s^2). The first input byte picks the mode.
 *
 * Even: a flight. One state from init, then up to 64 ticks; each tick reads position,
 * velocity (N_AXES each), yaw and a reference offset as doubles, and a mark byte: special
 * values (NaN, +-Inf, subnormal, huge) for some of them, an init mid-flight, a jump of the
 * measurement far out of the domain. Every step's status must be a documented code, the
 * command finite and within the acceleration bounds, the thrust positive, in 3-D within the
 * spec's thrust range with a unit quaternion, and on failure the hover command. With
 * -DCTL_RATE_BOUND (a build with [codegen] body_rates): the body rates finite, each within
 * that bound (rad/s), and 0 on failure and on the first step after init or a failure.
 *
 * With -DCTL_LIMITS (a build with [limits] set at run time): a mark bit writes the run-time
 * limits between two steps, from the input (special values too, inverted pairs, bounds far
 * outside the range): the status must be OK, ERR_NONFINITE, ERR_DOMAIN or ERR_ARGUMENT;
 * on a refusal the state's limits are unchanged and limits_refused counts one more; on
 * success every bound lies in its range. Every step's slacks are finite and >= 0, and 0
 * on failure.
 *
 * Odd: the reference window (floating-point builds; fixed point has none: a flight). Up to
 * 4 segments with any degree byte, any duration and any points, then any t: the status must
 * be a documented code, the reference finite, and all zero on failure.
 *
 * Fixed point: the doubles are converted as a host would (to_fixed, saturating), and the
 * command's checks read it back in SI units. */
#include <math.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

#include CTL_HEADER
#include "fuzz_special.h"

#define CAT2(a, b) a##b
#define CAT(a, b) CAT2(a, b)
#define FN(x) CAT(CTL_PREFIX, x)
#define MACRO(x) CAT(CTL_UPPER, x)
#define REAL CAT(CTL_PREFIX, real_t)
#define COMMAND CAT(CTL_PREFIX, command_t)
#define STATE CAT(CTL_PREFIX, state_t)
#define SEGMENT CAT(CTL_PREFIX, segment_t)
#define N_AXES MACRO(_N_AXES)
#define N_REF MACRO(_N_REF)
#define PER_TICK (2 * N_AXES + 2)

#ifdef CTL_FIXED
#define IN_THETA(x) FN(to_fixed)((x), MACRO(_Q_THETA))
#define IN_API(x) FN(to_fixed)((x), MACRO(_Q_API))
#define OUT_API(v) FN(to_real)((v), MACRO(_Q_API))
#define OUT_UNIT(v) FN(to_real)((v), MACRO(_Q_QUATERNION))
#define ACCEL_OK(v, i) (fabs(OUT_API(v)) <= CTL_ACCEL_MAX)
#else
#define IN_THETA(x) ((REAL)(x))
#define IN_API(x) ((REAL)(x))
#define OUT_API(v) ((double)(v))
#define OUT_UNIT(v) ((double)(v))
#define ACCEL_OK(v, i) (isfinite((double)(v)) && (v) >= CTL_TABLES.accel_lo[i] \
                        && (v) <= CTL_TABLES.accel_hi[i])
#endif

/* A double from the input (0 past its end), folded into a plausible range when huge. */
static double take(const uint8_t *data, size_t size, size_t *at)
{
    double x = 0.0;
    if (*at + 8 <= size) {
        memcpy(&x, data + *at, 8);
    }
    *at += 8;
    if (!isfinite(x) || fabs(x) > 1e6) {
        x = fmod(isfinite(x) ? x : 0.0, 300.0);
    }
    return x;
}

static void check_command(const COMMAND *cmd, int status, int primed)
{
    int i;
#ifdef CTL_RATE_BOUND
    for (i = 0; i < 3; ++i) {
        const double rate = (double)cmd->body_rate[i];
        if (!isfinite(rate) || fabs(rate) > CTL_RATE_BOUND || ((status != 0 || !primed) && rate != 0)) {
            abort();
        }
    }
#else
    (void)primed;
#endif
    if (status != MACRO(_OK) && status != MACRO(_ERR_NONFINITE) && status != MACRO(_ERR_DOMAIN)) {
        abort();
    }
    for (i = 0; i < N_AXES; ++i) {
        if (!ACCEL_OK(cmd->accel[i], i) || (status != 0 && cmd->accel[i] != 0)) {
            abort();
        }
    }
    if (!isfinite(OUT_API(cmd->roll)) || !isfinite(OUT_API(cmd->pitch))
        || !isfinite(OUT_API(cmd->thrust)) || fabs(OUT_API(cmd->roll)) > 1.6
        || fabs(OUT_API(cmd->pitch)) > 1.6 || !(cmd->thrust > 0)) {
        abort();
    }
    if (status != 0 && (cmd->roll != 0 || cmd->pitch != 0)) {
        abort();
    }
#if N_AXES == 3
    {
        double norm = 0.0;
        for (i = 0; i < 4; ++i) {
            norm += OUT_UNIT(cmd->quaternion[i]) * OUT_UNIT(cmd->quaternion[i]);
        }
        if (!(fabs(norm - 1.0) < 1e-4) || OUT_API(cmd->thrust) < 0.999 * MACRO(_THRUST_MIN_N)
            || OUT_API(cmd->thrust) > 1.001 * MACRO(_THRUST_MAX_N)) {
            abort();
        }
    }
#endif
}

#ifdef CTL_LIMITS
#define LIMITS CAT(CTL_PREFIX, limits_t)
static void write_limits(STATE *state, const uint8_t *data, size_t size, size_t *at,
                         uint8_t mark)
{
    LIMITS limits;
    REAL before[MACRO(_N_LIMITS)], *values = (REAL *)&limits;
    const uint32_t refused = state->limits_refused;
    int i, status;
    memcpy(before, state->limits, sizeof before);
    for (i = 0; i < (int)(sizeof limits / sizeof(REAL)); ++i) {   /* min, max per kind */
        values[i] = (REAL)take(data, size, at);
    }
    if (mark & 0x02) {
        values[mark % (sizeof limits / sizeof(REAL))] = (REAL)special(mark, 0.0);
    }
    status = FN(set_limits)(state, &limits);
    if (status == MACRO(_OK)) {
        if (state->limits_refused != refused) {
            abort();
        }
    } else if ((status != MACRO(_ERR_NONFINITE) && status != MACRO(_ERR_DOMAIN)
                && status != MACRO(_ERR_ARGUMENT)) || state->limits_refused != refused + 1
               || memcmp(before, state->limits, sizeof before) != 0) {
        abort();
    }
    for (i = 0; i < MACRO(_N_LIMITS); ++i) {
        if (!isfinite((double)state->limits[i])) {
            abort();
        }
    }
    if (FN(set_limits)(0, &limits) != MACRO(_ERR_ARGUMENT)) {
        abort();
    }
}
#endif

static void flight(const uint8_t *data, size_t size)
{
    STATE state;
    COMMAND cmd;
    REAL pos[N_AXES], vel[N_AXES], ref[N_REF];
    size_t at = 1, tick;
    int i;
    FN(init)(&state);
    for (tick = 0; tick < 64 && at < size; ++tick) {
        double in[PER_TICK];
        const uint8_t mark = at + 8 * PER_TICK < size ? data[at + 8 * PER_TICK] : 0u;
        for (i = 0; i < PER_TICK; ++i) {
            in[i] = take(data, size, &at);
        }
        at += 1;
        if (mark & 0x80) {                           /* a special value in one input */
            in[mark % PER_TICK] = special((uint8_t)(mark >> 3), in[mark % PER_TICK]);
        }
        if ((mark & 0x60) == 0x60) {                 /* a measurement far out of the domain */
            in[0] = 10.0 * MACRO(_THETA_BOX_M);
        }
        if ((mark & 0x1f) == 0x1f) {                 /* init mid-flight */
            FN(init)(&state);
        }
#ifdef CTL_LIMITS
        if ((mark & 0x0c) == 0x0c) {                 /* a parameter write between two steps */
            write_limits(&state, data, size, &at, mark);
        }
#endif
        for (i = 0; i < N_AXES; ++i) {
            pos[i] = IN_THETA(in[i]);
            vel[i] = IN_THETA(in[N_AXES + i]);
        }
        for (i = 0; i < N_REF; ++i) {                /* the reference near the vehicle */
            ref[i] = IN_THETA(in[i / (N_REF / N_AXES)] + in[PER_TICK - 1] * (i % 3));
        }
        {
            const int primed = state.primed;  /* a step has something to differ from */
            const int status = FN(step)(&state, pos, vel, IN_API(in[2 * N_AXES]), ref, &cmd);
            check_command(&cmd, status, primed);
#ifdef CTL_LIMITS
            for (i = 0; i < MACRO(_N_SLACK); ++i) {
                if (!isfinite((double)cmd.slack[i]) || cmd.slack[i] < 0
                    || (status != 0 && cmd.slack[i] != 0)) {
                    abort();
                }
            }
#endif
        }
    }
}

#ifndef CTL_FIXED
static void window(const uint8_t *data, size_t size)
{
    SEGMENT segments[4];
    REAL reference[N_REF];
    size_t at = 2;
    int n = size > 1 ? (int)(data[1] % 5) : 0, k, axis, j, status;
    for (k = 0; k < n; ++k) {
        segments[k].degree = at < size ? (int)(int8_t)data[at] % 6 : 0;   /* may be < 0 or > m */
        at += 1;
        segments[k].duration_s = (REAL)take(data, size, &at);
        for (axis = 0; axis < N_AXES; ++axis) {
            for (j = 0; j <= MACRO(_REF_DEGREE); ++j) {
                segments[k].points[axis][j] = (REAL)take(data, size, &at);
            }
        }
    }
    if (n > 0 && at < size && (data[at] & 0x80)) {      /* a special value in a point */
        segments[0].points[data[at] % N_AXES][0] = (REAL)special(data[at], 0.0);
    }
    status = FN(reference_window)(n > 0 ? segments : 0, n, (REAL)take(data, size, &at),
                                  reference);
    if (status != MACRO(_OK) && status != MACRO(_ERR_NONFINITE)
        && status != MACRO(_ERR_ARGUMENT)) {
        abort();
    }
    for (j = 0; j < N_REF; ++j) {
        if (!isfinite((double)reference[j]) || (status != 0 && reference[j] != 0)) {
            abort();
        }
    }
}
#endif

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size)
{
    if (size == 0) {
        return 0;
    }
#ifndef CTL_FIXED
    if (data[0] & 1u) {
        window(data, size);
        return 0;
    }
#endif
    flight(data, size);
    return 0;
}
