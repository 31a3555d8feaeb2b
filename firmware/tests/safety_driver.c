/* A line-driven harness of asn_safety for the host's property test (tests/test_safety_vectors.py),
 * which runs the Python SafetySupervisor on the same ticks and compares. One unit; commands on
 * stdin, one a line, each answered with one line on stdout:
 *
 *   L pmin pmax vmax tmax fade wdog sat tau_c q  -> "L <asn_limits_check>"; a fresh unit
 *   T t_us rx_us pos vel cmd                     -> "T out state cause ev_kind ev_cause ev_value
 *                                                    ev_limit heat"
 *   S                                            -> "S state"          (asn_safety_stop)
 *   R                                            -> "R result state"   (asn_safety_reset)
 *   X t_us cause                                 -> "X tripped state"  (asn_safety_trip)
 *
 * Numbers are read with strtod (so "nan", "inf" work) and rounded to float; floats are printed
 * with 9 significant digits, which round-trip float32 exactly.
 */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "asn_safety.h"

static float next_float(char **p) {
  char *end;
  double v = strtod(*p, &end);
  *p = end;
  return (float)v;
}

static uint64_t next_u64(char **p) {
  char *end;
  unsigned long long v = strtoull(*p, &end, 10);
  *p = end;
  return (uint64_t)v;
}

int main(void) {
  static char line[1024];
  asn_safety s;
  asn_limits l;
  memset(&l, 0, sizeof l);
  asn_safety_init(&s);
  while (fgets(line, sizeof line, stdin) != NULL) {
    char *p = line + 1;
    switch (line[0]) {
      case 'L':
        l.position_min_rad = next_float(&p);
        l.position_max_rad = next_float(&p);
        l.velocity_max_rad_s = next_float(&p);
        l.torque_max_nm = next_float(&p);
        l.fade_time_s = next_float(&p);
        l.watchdog_timeout_s = next_float(&p);
        l.saturation_fault_s = next_float(&p);
        l.thermal_continuous_nm = next_float(&p);
        l.thermal_capacity_nm2s = next_float(&p);
        asn_safety_init(&s);
        printf("L %d\n", asn_limits_check(&l));
        break;
      case 'T': {
        asn_event ev;
        uint64_t t_us = next_u64(&p), rx_us = next_u64(&p);
        float pos = next_float(&p), vel = next_float(&p), cmd = next_float(&p);
        float out = asn_safety_tick(&s, &l, t_us, rx_us, pos, vel, cmd, &ev);
        printf("T %.9g %d %d %d %d %.9g %.9g %.9g\n", (double)out, s.state, s.cause, ev.kind,
               ev.cause, (double)ev.value, (double)ev.limit, (double)s.thermal_e);
        break;
      }
      case 'S':
        asn_safety_stop(&s);
        printf("S %d\n", s.state);
        break;
      case 'R': {
        int r = asn_safety_reset(&s, &l);
        printf("R %d %d\n", r, s.state);
        break;
      }
      case 'X': {
        uint64_t t_us = next_u64(&p);
        int cause = (int)strtol(p, NULL, 10);
        int r = asn_safety_trip(&s, t_us, (uint8_t)cause);
        printf("X %d %d\n", r, s.state);
        break;
      }
      default:
        if (line[0] != '\n' && line[0] != '\0') {
          fprintf(stderr, "unknown command: %s", line);
          return 2;
        }
    }
  }
  return 0;
}
