/* franka_stub.h: a stand-in robot interface in the shape of a libfranka
   torque control loop, so that docs/deploy.md's embedding example compiles
   (and runs, against franka_stub.c) without a robot. It is udejax's own,
   minimal and in C; a real host uses its robot's library instead, whose
   names, frames and sign conventions it must check against the comments
   here. */
#ifndef FRANKA_STUB_H
#define FRANKA_STUB_H

/* The robot's joints: 7, as the panda's; -DSTUB_JOINTS=2 for Table I's
   arm. The examples refuse to compile unless the exported controller has
   as many. */
#ifndef STUB_JOINTS
#define STUB_JOINTS 7
#endif

/* What the robot reports every cycle, in its base frame. */
typedef struct {
    double q[STUB_JOINTS];   /* joint angles [rad] */
    double dq[STUB_JOINTS];  /* joint velocities [rad/s] */
    double O_T_EE[16];       /* end-effector pose, 4 x 4 column-major: position in [12], [13], [14] [m] */
    double O_F_ext[6];       /* force [N] and moment [N m] that the environment exerts on the end effector */
} stub_robot_state;

/* What the callback commands for the cycle. */
typedef struct {
    double tau_J_d[STUB_JOINTS];  /* joint torques [N m], on top of the robot's own gravity compensation if any */
    int motion_finished;          /* non-zero: end the loop; this return's torques are not applied */
} stub_torques;

/* Called once a cycle (1 ms); period_s is the time since the previous call:
   0 at the first, a multiple of 1 ms above 1 ms after missed cycles. */
typedef stub_torques (*stub_torque_callback)(const stub_robot_state *state, double period_s);

/* Runs the callback until it returns motion_finished (then returns 0), or
   until the robot stops the motion itself, e.g. by a reflex or for a lost
   connection (then returns non-zero). */
int robot_control(stub_torque_callback callback);

/* The robot model's Jacobian of the end effector at state's q, in the base
   frame: 6 x STUB_JOINTS, column-major, linear rows [m/rad] then angular [rad/rad]. */
void model_zero_jacobian(const stub_robot_state *state, double O_J[6 * STUB_JOINTS]);

#endif /* FRANKA_STUB_H */
