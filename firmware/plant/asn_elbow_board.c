/* The elbow as a board (asn_elbow_board.h). */
#include "asn_elbow_board.h"

#include <math.h> /* INFINITY */
#include <string.h>

#define ASN_DEG_F 0.0174532925f /* rad per degree */

void asn_elbow_board(asn_board *b, const char *name, const char *firmware, uint16_t rate_hz,
                     uint16_t max_rate_hz) {
  memset(b, 0, sizeof *b);
  b->name = name;
  b->firmware = firmware;
  b->sensors = ASN_SENSOR_POSITION | ASN_SENSOR_VELOCITY; /* no torque sensor: NaN torque */
  b->commands = ASN_COMMAND_TORQUE;
  b->n_dofs = 1;
  /* HELLO: what `asneeded session run --device serial:PATH` takes for the elbow: the
   * emulator's actuator limit, range and encoder (src/asneeded/devices/sim.py MAHI_DOFS and
   * mahi_info: 10 N m, -10 to 150 degrees, 40,000 counts per rev) */
  b->dof_name[0] = "elbow";
  b->torque_limit_nm[0] = 10.0f;
  b->position_min_rad[0] = -10.0f * ASN_DEG_F;
  b->position_max_rad[0] = 150.0f * ASN_DEG_F;
  b->position_offset_rad[0] = 0.0f;
  b->encoder_counts_per_rev[0] = 40000u;
  /* the device's own speed limit: above the host supervisor's 8 rad/s (TherapyConfig), below
   * the ~23 rad/s the plant reaches under full torque from stop to stop */
  b->velocity_max_rad_s[0] = 15.0f;
  /* an encoder jump: faster than the plant can move at all (10 N m / 0.2 N m s/rad = 50 rad/s
   * is its terminal speed without gravity or stops) */
  b->jump_speed_rad_s = 50.0f;
  b->fade_time_s = 0.2f; /* the host supervisor's default fade */
  b->thermal_continuous_nm = (float)INFINITY; /* i2t off unless the board sets it */
  b->thermal_capacity_nm2s = (float)INFINITY;
  b->rate_hz = rate_hz;
  b->max_rate_hz = max_rate_hz;
  b->host_timeout_s = 0.1f;  /* the emulator's default */
  b->bad_frames_limit = 10u; /* the protocol's suggestion, the emulator's */
}
