/* closed_loop.c: Table I's arm against the paper's wall, integrated in C,
   with the exported UDE controller in the loop.

   It mirrors udejax's sampled-data rollout (udejax/_engine/sampled.py) for
   Table I's arm, so that tests/test_export.py can hold the C loop's
   end-effector path to udejax's: every controller period, the controller
   samples the state (x, xdot and the wall's force f at that instant), and
   its joint torque is then held (zero-order hold) over `hold` RK4 steps of
   the plant at DT. As in udejax's sampled path (kernel.plant_rk4_step),
   the wall law is evaluated as written at every RK4 stage: the sampled
   path does not locate contact switches inside a step (only the
   continuous path does), so neither does this loop.

   Build: cc -std=c99 -I<export dir> closed_loop.c <export dir>/ude_controller.c -lm
   Run:   ./closed_loop T_FINAL   (seconds; a whole number of periods)
   Prints one line per controller sample k = 0 .. T_FINAL * rate:
   "k x1 x2 tau1 tau2" [-, m, m, N m, N m], the state before that sample's
   hold and the torque held from it, to 17 significant digits. */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>

#include "ude_controller.h"

#define DT 1e-4 /* the plant's step [s]: the paper scenario's dt */

/* Table I's arm (udejax/_plant.py, table1_arm): link masses [kg], lengths
   [m], inertias about the centres of mass [kg m^2], gravity along -x2
   [m/s^2]; no payload and no joint friction. Each centre of mass at l/2. */
static const double M1 = 2.00, M2 = 0.85, L1 = 1.00, L2 = 0.80, I1 = 0.500, I2 = 0.136, G = 9.81;

/* The paper's wall (udejax/_wall.py, paper_wall): the plane x1 = XW [m],
   stiffness KW [N/m], damping BW [N s/m], friction MU [-] with the tanh
   width VEPS [m/s] of its slip law. */
static const double XW = 1.16, KW = 1000.0, BW = 1.0, MU = 0.0, VEPS = 1e-3;

/* End-effector position x [m], velocity xdot = J qdot [m/s] and Jacobian J
   (row-major 2x2) [m/rad] at the joint state (q, qdot). */
static void kinematics(const double q[2], const double qdot[2], double x[2], double xdot[2], double J[4])
{
    double s1 = sin(q[0]), c1 = cos(q[0]), s12 = sin(q[0] + q[1]), c12 = cos(q[0] + q[1]);
    x[0] = L1 * c1 + L2 * c12;
    x[1] = L1 * s1 + L2 * s12;
    J[0] = -L1 * s1 - L2 * s12;
    J[1] = -L2 * s12;
    J[2] = L1 * c1 + L2 * c12;
    J[3] = L2 * c12;
    xdot[0] = J[0] * qdot[0] + J[1] * qdot[1];
    xdot[1] = J[2] * qdot[0] + J[3] * qdot[1];
}

/* The wall's force f [N] on the arm (udejax/_wall.py, contact_force): with
   the depth d = x1 - XW and push = KW d + BW xdot1, the normal force is push
   while d > 0 and push > 0 (push-only Kelvin-Voigt), else 0; it pushes the
   arm back along -x1, and friction -MU f_n tanh(xdot2 / VEPS) acts along x2. */
static void wall_force(const double x[2], const double xdot[2], double f[2])
{
    double depth = x[0] - XW, push = KW * depth + BW * xdot[0];
    double fn = (depth > 0 && push > 0) ? push : 0.0;
    f[0] = -fn;
    f[1] = -MU * fn * tanh(xdot[1] / VEPS);
}

/* The plant (1), M(q) qddot + C(q, qdot) qdot + G(q) = tau + J^T f, as
   udejax's Arm: y = (q1, q2, qdot1, qdot2), tau the held joint torque [N m];
   writes ydot. */
static void plant_rate(const double y[4], const double tau[2], double ydot[4])
{
    const double q[2] = {y[0], y[1]}, qdot[2] = {y[2], y[3]};
    double x[2], xdot[2], J[4], f[2];
    kinematics(q, qdot, x, xdot, J);
    wall_force(x, xdot, f);
    /* Link 2 about the elbow: first moment m2 lc2 and inertia m2 lc2^2 + I2. */
    const double lc1 = L1 / 2, lc2 = L2 / 2;
    const double moment2 = M2 * lc2, m22 = M2 * lc2 * lc2 + I2;
    /* M(q) (Arm.mass_matrix). */
    double c2 = cos(q[1]), s2 = sin(q[1]);
    double m12 = m22 + L1 * moment2 * c2;
    double m11 = M1 * lc1 * lc1 + I1 + M2 * L1 * L1 + 2 * m12 - m22;
    /* C(q, qdot) qdot from the Christoffel symbols, h = l1 m2 lc2 sin q2
       (Arm.coriolis_matrix), and G(q) with gravity along -x2 (Arm.gravity). */
    double h = L1 * moment2 * s2;
    double cq1 = -h * qdot[1] * qdot[0] - h * (qdot[0] + qdot[1]) * qdot[1];
    double cq2 = h * qdot[0] * qdot[0];
    double g2 = moment2 * G * cos(q[0] + q[1]);
    double g1 = (M1 * lc1 + M2 * L1) * G * cos(q[0]) + g2;
    /* The total joint torque: the actuators' plus the wall's J^T f. */
    double r1 = tau[0] + J[0] * f[0] + J[2] * f[1] - cq1 - g1;
    double r2 = tau[1] + J[1] * f[0] + J[3] * f[1] - cq2 - g2;
    /* qddot = M^-1 r by Cramer's rule (M is symmetric 2x2). */
    double det = m11 * m22 - m12 * m12;
    ydot[0] = qdot[0];
    ydot[1] = qdot[1];
    ydot[2] = (m22 * r1 - m12 * r2) / det;
    ydot[3] = (m11 * r2 - m12 * r1) / det;
}

/* One classic RK4 step of the plant over DT under the held torque. */
static void rk4_step(double y[4], const double tau[2])
{
    double k1[4], k2[4], k3[4], k4[4], v[4];
    int i;
    plant_rate(y, tau, k1);
    for (i = 0; i < 4; i++) v[i] = y[i] + 0.5 * DT * k1[i];
    plant_rate(v, tau, k2);
    for (i = 0; i < 4; i++) v[i] = y[i] + 0.5 * DT * k2[i];
    plant_rate(v, tau, k3);
    for (i = 0; i < 4; i++) v[i] = y[i] + DT * k3[i];
    plant_rate(v, tau, k4);
    for (i = 0; i < 4; i++) y[i] += (DT / 6) * (k1[i] + 2 * k2[i] + 2 * k3[i] + k4[i]);
}

int main(int argc, char **argv)
{
    if (argc != 2) {
        fprintf(stderr, "usage: %s T_FINAL\n", argv[0]);
        return 2;
    }
    const double t_final = atof(argv[1]);
    const long samples = lround(t_final * UDE_CONTROLLER_RATE_HZ);
    /* Plant steps per controller period: a whole number, as export_c requires. */
    const long hold = lround(1.0 / (UDE_CONTROLLER_RATE_HZ * DT));
    /* The paper's start: q(0) = (pi/2, -pi/2) [rad] at rest, i.e. x(0) = (0.8, 1.0) m. */
    double y[4] = {1.5707963267948966, -1.5707963267948966, 0.0, 0.0};
    ude_controller_state ctl;
    ude_controller_init(&ctl);
    for (long k = 0; k <= samples; k++) {
        const double q[2] = {y[0], y[1]}, qdot[2] = {y[2], y[3]};
        double x[2], xdot[2], J[4], f[2], F[2], tau[2];
        kinematics(q, qdot, x, xdot, J);
        wall_force(x, xdot, f);
        int status = ude_controller_step(&ctl, q, x, xdot, f, F, tau);
        if (status & UDE_CONTROLLER_BAD_INPUT) {
            fprintf(stderr, "sample %ld: the state is not finite\n", k);
            return 1;
        }
        printf("%ld %.17g %.17g %.17g %.17g\n", k, x[0], x[1], tau[0], tau[1]);
        for (long i = 0; i < hold; i++) rk4_step(y, tau);
    }
    return 0;
}
