/* libFuzzer target for a generated controller (built with -DCTL_HEADER, -DCTL_PREFIX,
 * -DCTL_TABLES). Each input is read as doubles: theta, then x, y, vx, vy, yaw; a byte
 * pattern picks special values (NaN, +-Inf, subnormal, huge) for some of them. Every
 * output must be finite, the step's command within the spec's acceleration bounds and
 * a level-or-bounded attitude, the status one of the documented codes. Each input runs
 * two steps from a fresh state (the first records, the second runs the estimator).
 * With -DCTL_FIXED (real = "fixed") the input is raw int32 values instead, any bit
 * pattern, and -DCTL_ACCEL_Q16 gives the largest |acceleration bound| in Q16. */
#include <math.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

#include CTL_HEADER
#include "fuzz_special.h"

#define CAT2(a, b) a##b
#define CAT(a, b) CAT2(a, b)
#define FN(x) CAT(CTL_PREFIX, x)
#define REAL CAT(CTL_PREFIX, real_t)
#define COMMAND CAT(CTL_PREFIX, command_t)
#define STATE CAT(CTL_PREFIX, state_t)
#define N_IN (CTL_N_THETA + 5)

#ifdef CTL_FIXED
int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size)
{
    int32_t in[N_IN];
    REAL theta[CTL_N_THETA], z[CTL_N_Z], pos[2], vel[2], ref[CTL_N_THETA - 4];
    COMMAND cmd;
    STATE state;
    size_t i;
    int status;
    memset(in, 0, sizeof in);
    for (i = 0; i < N_IN && (i + 1) * 4 <= size; ++i) {
        memcpy(&in[i], data + 4 * i, 4);
        if (size > 4 * N_IN && (data[4 * N_IN] & 1u)) {  /* mostly near the box */
            in[i] %= 1 << 29;
        }
    }
    for (i = 0; i < CTL_N_THETA; ++i) {
        theta[i] = in[i];
    }
    status = FN(solve)(theta, z);
    if (status != 0 && status != -2 && status != -3) {
        abort();
    }
    for (i = 0; i < CTL_N_Z; ++i) {
        if (status != 0 && z[i] != 0) {
            abort();
        }
    }
    for (i = 0; i < CTL_N_THETA - 4; ++i) {
        ref[i] = theta[i];
    }
    pos[0] = in[CTL_N_THETA];
    pos[1] = in[CTL_N_THETA + 1];
    vel[0] = in[CTL_N_THETA + 2];
    vel[1] = in[CTL_N_THETA + 3];
    FN(init)(&state);  /* two steps per input: the first records, the second estimates */
    (void)FN(step)(&state, pos, vel, in[CTL_N_THETA + 4], ref, &cmd);
    status = FN(step)(&state, pos, vel, in[CTL_N_THETA + 4], ref, &cmd);
    if (status != 0 && status != -2) {
        abort();
    }
    for (i = 0; i < 2; ++i) {
        if (cmd.accel[i] < -CTL_ACCEL_Q16 || cmd.accel[i] > CTL_ACCEL_Q16) {
            abort();
        }
    }
    if (cmd.roll < -104858 || cmd.roll > 104858 || cmd.pitch < -104858 || cmd.pitch > 104858
        || cmd.thrust <= 0) {  /* |angle| <= 1.6 rad */
        abort();
    }
    return 0;
}
#else
int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size)
{
    double in[N_IN];
    REAL theta[CTL_N_THETA], z[CTL_N_Z], pos[2], vel[2], ref[CTL_N_THETA - 4];
    COMMAND cmd;
    STATE state;
    size_t i;
    int status;
    memset(in, 0, sizeof in);
    for (i = 0; i < N_IN && (i + 1) * 8 <= size; ++i) {
        memcpy(&in[i], data + 8 * i, 8);
        if (!isfinite(in[i]) || fabs(in[i]) > 1e6) {
            in[i] = fmod(isfinite(in[i]) ? in[i] : 0.0, 3000.0);  /* mostly plausible... */
        }
    }
    for (i = 0; i < N_IN && 8 * N_IN + i < size; ++i) {              /* ...unless marked */
        if (data[8 * N_IN + i] & 0x80) {
            in[i] = special(data[8 * N_IN + i], in[i]);
        }
    }
    for (i = 0; i < CTL_N_THETA; ++i) {
        theta[i] = (REAL)in[i];
    }
    status = FN(solve)(theta, z);
    if (status != 0 && status != -1 && status != -2 && status != -3) {
        abort();
    }
    for (i = 0; i < CTL_N_Z; ++i) {
        if (!isfinite((double)z[i]) || (status != 0 && z[i] != 0)) {
            abort();
        }
    }
    for (i = 0; i < CTL_N_THETA - 4; ++i) {
        ref[i] = theta[i];
    }
    pos[0] = (REAL)in[CTL_N_THETA];
    pos[1] = (REAL)in[CTL_N_THETA + 1];
    vel[0] = (REAL)in[CTL_N_THETA + 2];
    vel[1] = (REAL)in[CTL_N_THETA + 3];
    FN(init)(&state);  /* two steps per input: the first records, the second estimates */
    (void)FN(step)(&state, pos, vel, (REAL)in[CTL_N_THETA + 4], ref, &cmd);
    status = FN(step)(&state, pos, vel, (REAL)in[CTL_N_THETA + 4], ref, &cmd);
    if (status != 0 && status != -1 && status != -2) {
        abort();
    }
    for (i = 0; i < 2; ++i) {
        if (!isfinite((double)cmd.accel[i]) || cmd.accel[i] < CTL_TABLES.accel_lo[i]
            || cmd.accel[i] > CTL_TABLES.accel_hi[i]) {
            abort();
        }
    }
    if (!isfinite((double)cmd.roll) || !isfinite((double)cmd.pitch) || !isfinite((double)cmd.thrust)
        || fabs((double)cmd.roll) > 1.6 || fabs((double)cmd.pitch) > 1.6 || cmd.thrust <= 0) {
        abort();
    }
    return 0;
}
#endif
