/* The joint plant of asn_plant.h: one rigid joint with a passive limb, for the boards that
 * have no real joint.
 *
 *   J q'' = tau - b q' - G sin(q - q_down) + tau_stop(q, q')                 (asn_plant.h)
 *   tau_stop = -k (q - stop) - c q'   beyond an end stop, else 0
 *
 * Semi-implicit (symplectic) Euler in fixed steps h: q' += h q''(q, q'); q += h q'.
 *
 * The state is kept in float (the header's), but each call of asn_plant_advance integrates in
 * double locals and stores once: a step moves the angle by h q' (1e-4 s at 0.01 rad/s is
 * 1e-6 rad), below a float's resolution near 2 rad (2.4e-7 rad) in too few bits, so float
 * steps would lose slow motion. The plant is the test bench's joint, not firmware: a board
 * without a double FPU pays a few soft-float operations per step.
 */
#include "asn_plant.h"

#include <math.h>

#define ASN_PI 3.14159265358979

/* The elbow of the emulator's virtual patient (src/asneeded/models/joint_presets.py, _ANATOMY
 * "elbow", and src/asneeded/devices/sim.py, MAHI_DOFS "elbow"), relaxed: its passive joint
 * stiffness and the patient's own muscles are left out (the header's plant has neither). */
asn_plant_params asn_plant_elbow(void) {
  asn_plant_params p;
  /* 0.079 kg m^2 forearm and hand about the elbow (Winter's table, joint_presets.py) + 0.05 the
   * robot's elbow link (chosen there) */
  p.inertia_kgm2 = 0.129f;
  /* 0.1 limb + 0.1 robot viscous friction, N m s/rad (joint_presets.py, chosen there) */
  p.damping_nms_rad = 0.2f;
  /* G = (1.20 kg * 0.110 m + 0.45 kg * 0.351 m) * 9.81 m/s^2 = 2.85 N m (joint_presets.py) */
  p.gravity_nm = 2.85f;
  /* the upper arm hangs beside the trunk: the forearm hangs at full extension, 0 rad
   * (joint_presets.py: hang_angle_deg 0, gravity -G sin(theta)) */
  p.down_rad = 0.0f;
  /* the MAHI Exo-II elbow's mechanical range, -10 to 150 degrees (sim.py MAHI_DOFS), the HELLO
   * range of the posix board */
  p.stop_min_rad = (float)(-10.0 * ASN_PI / 180.0);
  p.stop_max_rad = (float)(150.0 * ASN_PI / 180.0);
  /* end stops (chosen): 5000 N m/rad holds the actuator's 10 N m within 0.002 rad, and the
   * forearm dropped from the upper stop (5.3 J of gravity's work at most) within 0.05 rad
   * (2.6 degrees); 20 N m s/rad is 0.4 of critical damping (2 sqrt(k J) = 51) */
  p.stop_stiffness_nm_rad = 5000.0f;
  p.stop_damping_nms_rad = 20.0f;
  /* 0.1 ms: sqrt(k / J) h = 0.02 and c h / J = 0.016, far inside the method's stability bound */
  p.step_s = 1e-4f;
  return p;
}

void asn_plant_init(asn_plant *pl, const asn_plant_params *p, float q0_rad, uint64_t t_us) {
  pl->p = *p;
  pl->q = q0_rad;
  pl->qd = 0.0f;
  pl->tau = 0.0f;
  pl->t_us = t_us;
}

void asn_plant_set_torque(asn_plant *pl, float tau_nm) { pl->tau = tau_nm; }

/* q'' of the plant's equation at (q, qd), rad/s^2. */
static double acceleration(const asn_plant_params *p, double tau, double q, double qd) {
  double stop = 0.0;
  if (q < (double)p->stop_min_rad)
    stop = (double)p->stop_stiffness_nm_rad * ((double)p->stop_min_rad - q) -
           (double)p->stop_damping_nms_rad * qd;
  else if (q > (double)p->stop_max_rad)
    stop = (double)p->stop_stiffness_nm_rad * ((double)p->stop_max_rad - q) -
           (double)p->stop_damping_nms_rad * qd;
  const double gravity = (double)p->gravity_nm * sin(q - (double)p->down_rad);
  return (tau - (double)p->damping_nms_rad * qd - gravity + stop) / (double)p->inertia_kgm2;
}

void asn_plant_advance(asn_plant *pl, uint64_t t_us) {
  const asn_plant_params *p = &pl->p;
  double step_us_f = (double)p->step_s * 1e6;
  uint64_t step_us, steps;
  double h, q, qd, tau;
  if (t_us <= pl->t_us) return;
  step_us = step_us_f < 1.0 ? 1u : (uint64_t)(step_us_f + 0.5); /* whole µs */
  steps = (t_us - pl->t_us) / step_us;
  if (steps == 0u) return;
  h = (double)step_us * 1e-6;
  q = (double)pl->q;
  qd = (double)pl->qd;
  tau = (double)pl->tau;
  for (uint64_t k = 0; k < steps; k++) {
    qd += h * acceleration(p, tau, q, qd); /* semi-implicit Euler: the new speed moves q */
    q += h * qd;
  }
  pl->q = (float)q;
  pl->qd = (float)qd;
  pl->t_us += steps * step_us;
}

void asn_plant_command(asn_plant *pl, uint64_t t_us, float tau_nm) {
  asn_plant_advance(pl, t_us); /* the old torque up to now */
  asn_plant_set_torque(pl, tau_nm);
}

int32_t asn_plant_encoder(asn_plant *pl, uint64_t t_us, uint32_t counts_per_rev) {
  double counts;
  asn_plant_advance(pl, t_us);
  /* count = angle / (2 pi / counts_per_rev), to the nearest (no libm: half away from zero) */
  counts = (double)pl->q * ((double)counts_per_rev / 6.283185307179586);
  return counts >= 0.0 ? (int32_t)(counts + 0.5) : -(int32_t)(0.5 - counts);
}
