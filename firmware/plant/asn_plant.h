/* A simple joint plant, in C, for the boards that have no real joint (posix, and the Cortex-M
 * board under QEMU): one rigid joint with a passive limb strapped to it.
 *
 *   (J_robot + J_limb) * q'' = tau_motor - b * q' - m g l * sin(q - q_down) + tau_stop(q, q')
 *
 * with viscous damping b, gravity of the limb's lumped mass about the joint, and end stops as
 * stiff springs with damping beyond [stop_min_rad, stop_max_rad]. Integrated by semi-implicit
 * Euler in fixed steps of step_s; asn_plant_advance() runs whole steps up to a time, holding the
 * motor torque, so that the plant keeps real time whatever the loop's jitter.
 */
#ifndef ASN_PLANT_H
#define ASN_PLANT_H

#include <stdint.h>

typedef struct {
  float inertia_kgm2;      /* robot + limb about the joint, kg·m² (> 0) */
  float damping_nms_rad;   /* viscous, N·m·s/rad (>= 0) */
  float gravity_nm;        /* m g l of the limb, N·m (>= 0) */
  float down_rad;          /* the angle at which gravity's torque is zero (the limb hangs) */
  float stop_min_rad, stop_max_rad;    /* end stops */
  float stop_stiffness_nm_rad;         /* end-stop spring, N·m/rad */
  float stop_damping_nms_rad;          /* end-stop damping, N·m·s/rad */
  float step_s;                        /* integration step, s (e.g. 1e-4) */
} asn_plant_params;

typedef struct {
  asn_plant_params p;
  float q, qd;        /* angle rad, speed rad/s */
  float tau;          /* the motor torque held, N·m */
  uint64_t t_us;      /* the plant's time */
} asn_plant;

/* An elbow with a relaxed forearm (the emulator's elbow; docs/firmware.md gives the numbers). */
asn_plant_params asn_plant_elbow(void);
void asn_plant_init(asn_plant *pl, const asn_plant_params *p, float q0_rad, uint64_t t_us);
/* Advance in whole steps until t_us, holding the motor torque tau. */
void asn_plant_advance(asn_plant *pl, uint64_t t_us);
/* The motor torque from now on, N·m. */
void asn_plant_set_torque(asn_plant *pl, float tau_nm);

/* A board's HAL over the plant (asn_hal.h): the motor command at t_us (the plant first advanced
 * to t_us under the old torque), and the encoder count at t_us, the angle on a grid of
 * 2 pi / counts_per_rev rad, rounded to the nearest count. */
void asn_plant_command(asn_plant *pl, uint64_t t_us, float tau_nm);
int32_t asn_plant_encoder(asn_plant *pl, uint64_t t_us, uint32_t counts_per_rev);

#endif
