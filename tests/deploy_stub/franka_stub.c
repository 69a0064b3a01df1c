/* franka_stub.c: a robot that does not move, for running docs/deploy.md's
   Table I example in a test (build with -DSTUB_JOINTS=2): Table I's arm
   held at the paper's start pose q = (pi/2, -pi/2), x = (0.8, 1.0) m, out
   of contact, one cycle every 1 ms. It shows that the example runs to its
   end; what the controller commands is checked against udejax in
   tests/test_export.py. */
#include <math.h>

#include "franka_stub.h"

#if STUB_JOINTS != 2
#error "franka_stub.c is Table I's 2-joint arm: build it with -DSTUB_JOINTS=2"
#endif

#define MAX_CYCLES 1000000L  /* a callback that never finishes is the example's bug: stop it */

static const double L1 = 1.0, L2 = 0.8;  /* Table I's links [m] */

static stub_robot_state held_state(void)
{
    stub_robot_state s = {{0.0}, {0.0}, {0.0}, {0.0}};
    s.q[0] = 1.5707963267948966;
    s.q[1] = -1.5707963267948966;
    s.O_T_EE[0] = s.O_T_EE[5] = s.O_T_EE[10] = s.O_T_EE[15] = 1.0;
    s.O_T_EE[12] = 0.8;
    s.O_T_EE[13] = 1.0;
    return s;
}

int robot_control(stub_torque_callback callback)
{
    stub_robot_state s = held_state();
    for (long k = 0; k < MAX_CYCLES; k++)
        if (callback(&s, k == 0 ? 0.0 : 0.001).motion_finished) return 0;
    return 1;
}

void model_zero_jacobian(const stub_robot_state *state, double O_J[6 * STUB_JOINTS])
{
    /* Table I's planar arm: x = l1 (cos q1, sin q1) + l2 (cos q12, sin q12). */
    double q12 = state->q[0] + state->q[1];
    for (int i = 0; i < 6 * STUB_JOINTS; i++) O_J[i] = 0.0;
    O_J[0] = -L1 * sin(state->q[0]) - L2 * sin(q12);
    O_J[1] = L1 * cos(state->q[0]) + L2 * cos(q12);
    O_J[6] = -L2 * sin(q12);
    O_J[7] = L2 * cos(q12);
    O_J[5] = O_J[11] = 1.0;  /* both joints turn about the base frame's z */
}
