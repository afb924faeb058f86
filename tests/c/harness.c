/* Test harness for a generated controller. Each input line: theta (N_THETA numbers),
 * then x, y, vx, vy, yaw. Calls <name>_solve(theta) and <name>_step(position, velocity,
 * yaw, reference = the first N_REF entries of theta) on a freshly initialised state; prints
 * both with full precision.
 * Built by tests/test_build.py with -DCTL_HEADER and -DCTL_PREFIX set per controller. */
#include <stdio.h>
#include <stdlib.h>

#include CTL_HEADER

#define CAT2(a, b) a##b
#define CAT(a, b) CAT2(a, b)
#define FN(x) CAT(CTL_PREFIX, x)
#define REAL CAT(CTL_PREFIX, real_t)
#define COMMAND CAT(CTL_PREFIX, command_t)
#define STATE CAT(CTL_PREFIX, state_t)

int main(void)
{
    double in[64];
    REAL theta[64], z[64], pos[2], vel[2], ref[64];
    COMMAND cmd;
    STATE state;
    int n_theta = CTL_N_THETA, n_z = CTL_N_Z, n_ref = CTL_N_THETA - 4, i, status;
    while (1) {
        for (i = 0; i < n_theta + 5; ++i) {
            if (scanf("%lf", &in[i]) != 1) {
                return 0;
            }
        }
        for (i = 0; i < n_theta; ++i) {
            theta[i] = (REAL)in[i];
        }
        status = FN(solve)(theta, z);
        printf("%d", status);
        for (i = 0; i < n_z; ++i) {
            printf(" %.17g", (double)z[i]);
        }
        for (i = 0; i < n_ref; ++i) {
            ref[i] = theta[i];
        }
        pos[0] = (REAL)in[n_theta];
        pos[1] = (REAL)in[n_theta + 1];
        vel[0] = (REAL)in[n_theta + 2];
        vel[1] = (REAL)in[n_theta + 3];
        FN(init)(&state);  /* every line a first step: what a fresh controller returns */
        status = FN(step)(&state, pos, vel, (REAL)in[n_theta + 4], ref, &cmd);
        printf(" %d %.17g %.17g %.17g %.17g %.17g\n", status, (double)cmd.accel[0],
               (double)cmd.accel[1], (double)cmd.roll, (double)cmd.pitch, (double)cmd.thrust);
    }
}
