/* The safety vectors (tests/data/safety_vectors.json) on the device's asn_safety: every tick of
 * every scenario (its actions, output, state, cause, event and i2t heat) and every limits case.
 * Prints each failure by scenario and tick and a summary line "safety_vectors: N passed, M
 * failed" (one check per tick and per limits case); exits 1 on any failure.
 *
 *   test_safety tests/data/safety_vectors.json
 *
 * A host test program: it reads the file with cJSON (which allocates) and computes in double
 * where it converts the file's numbers; the unit under test is float only.
 */
#include <cjson/cJSON.h>
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "asn_safety.h"

typedef struct {
  int code;
  const char *name;
} named;

/* Names from the enums themselves, so a renumbered enum keeps its names here (the Python test
 * compares names and numbers with the host's). */
static const named STATES[] = {{ASN_STATE_OK, "OK"},
                               {ASN_STATE_FADING_STOP, "FADING_STOP"},
                               {ASN_STATE_STOPPED, "STOPPED"},
                               {ASN_STATE_FAULT_FADING, "FAULT_FADING"},
                               {ASN_STATE_FAULT, "FAULT"}};
static const named CAUSES[] = {{ASN_CAUSE_NONE, "NONE"},
                               {ASN_CAUSE_POSITION_LIMIT, "POSITION_LIMIT"},
                               {ASN_CAUSE_VELOCITY_LIMIT, "VELOCITY_LIMIT"},
                               {ASN_CAUSE_TORQUE_SATURATION, "TORQUE_SATURATION"},
                               {ASN_CAUSE_NONFINITE_COMMAND, "NONFINITE_COMMAND"},
                               {ASN_CAUSE_NONFINITE_SENSOR, "NONFINITE_SENSOR"},
                               {ASN_CAUSE_WATCHDOG, "WATCHDOG"},
                               {ASN_CAUSE_OPERATOR_STOP, "OPERATOR_STOP"},
                               {ASN_CAUSE_DEVICE_FAULT, "DEVICE_FAULT"},
                               {ASN_CAUSE_THERMAL, "THERMAL"},
                               {ASN_CAUSE_ENCODER_JUMP, "ENCODER_JUMP"},
                               {ASN_CAUSE_BAD_FRAMES, "BAD_FRAMES"},
                               {-1, "FADING"}}; /* asn_safety_reset's "still fading" */
static const named EVENTS[] = {{ASN_EVENT_NONE, "NONE"},
                               {ASN_EVENT_FAULT, "FAULT"},
                               {ASN_EVENT_CLAMPED, "CLAMPED"}};
#define N_OF(a) (sizeof(a) / sizeof((a)[0]))

static const char *const LIMIT_FIELDS[9] = {
    "position_min_rad",   "position_max_rad",   "velocity_max_rad_s",
    "torque_max_nm",      "fade_time_s",        "watchdog_timeout_s",
    "saturation_fault_s", "thermal_continuous_nm", "thermal_capacity_nm2s"};

static double tol_abs = 1e-6, tol_rel = 1e-6;
static int failures_in_check; /* failures found in the current check (tick or limits case) */
static const char *where_scenario = "";
static int where_tick = -1;

static void fail(const char *what, double got, double want) {
  if (where_tick >= 0)
    printf("FAIL %s tick %d: %s %.9g, expected %.9g\n", where_scenario, where_tick, what, got,
           want);
  else
    printf("FAIL %s: %s %.9g, expected %.9g\n", where_scenario, what, got, want);
  ++failures_in_check;
}

static int code_of(const named *table, size_t n, const char *name) {
  size_t i;
  for (i = 0; i < n; ++i)
    if (strcmp(table[i].name, name) == 0) return table[i].code;
  return -1000; /* unknown name: fails every comparison */
}

static const char *name_of(const named *table, size_t n, int code) {
  size_t i;
  for (i = 0; i < n; ++i)
    if (table[i].code == code) return table[i].name;
  return "?";
}

/* A number of the file: a JSON number or "inf", "-inf", "nan". */
static double number(const cJSON *item) {
  if (cJSON_IsNumber(item)) return item->valuedouble;
  if (cJSON_IsString(item)) {
    if (strcmp(item->valuestring, "inf") == 0) return HUGE_VAL;
    if (strcmp(item->valuestring, "-inf") == 0) return -HUGE_VAL;
    if (strcmp(item->valuestring, "nan") == 0) return nan("");
  }
  printf("FAIL %s tick %d: a value is not a number\n", where_scenario, where_tick);
  ++failures_in_check;
  return nan("");
}

static double member(const cJSON *obj, const char *key) {
  return number(cJSON_GetObjectItemCaseSensitive(obj, key));
}

static const char *text(const cJSON *obj, const char *key) {
  const cJSON *item = cJSON_GetObjectItemCaseSensitive(obj, key);
  return cJSON_IsString(item) ? item->valuestring : "";
}

static int close_enough(double got, double want) {
  if (isnan(want)) return isnan(got);
  if (isinf(want)) return got == want;
  return fabs(got - want) <= tol_abs + tol_rel * fabs(want);
}

static void check_number(const char *what, float got, double want) {
  if (!close_enough((double)got, want)) fail(what, (double)got, want);
}

static void check_name(const char *what, const named *table, size_t n, int got,
                       const char *want) {
  if (got != code_of(table, n, want)) {
    printf("FAIL %s tick %d: %s %s, expected %s\n", where_scenario, where_tick, what,
           name_of(table, n, got), want);
    ++failures_in_check;
  }
}

/* Seconds of the file to the device's µs; the vectors' times are whole µs. */
static uint64_t micros(double t_s) {
  double us = t_s * 1e6;
  uint64_t u = (uint64_t)(us + 0.5);
  if (us < 0.0 || fabs((double)u - us) > 1e-6) {
    printf("FAIL %s tick %d: time %.17g s is not a whole, non-negative number of µs\n",
           where_scenario, where_tick, t_s);
    ++failures_in_check;
  }
  return u;
}

static asn_limits read_limits(const cJSON *obj) {
  asn_limits l;
  float *f[9];
  int i;
  f[0] = &l.position_min_rad;
  f[1] = &l.position_max_rad;
  f[2] = &l.velocity_max_rad_s;
  f[3] = &l.torque_max_nm;
  f[4] = &l.fade_time_s;
  f[5] = &l.watchdog_timeout_s;
  f[6] = &l.saturation_fault_s;
  f[7] = &l.thermal_continuous_nm;
  f[8] = &l.thermal_capacity_nm2s;
  for (i = 0; i < 9; ++i) *f[i] = (float)member(obj, LIMIT_FIELDS[i]);
  return l;
}

static void run_actions(asn_safety *s, const asn_limits *l, const cJSON *actions, uint64_t t_us) {
  const cJSON *a;
  cJSON_ArrayForEach(a, actions) {
    const char *what = text(a, "do");
    if (strcmp(what, "stop") == 0) {
      asn_safety_stop(s);
    } else if (strcmp(what, "reset") == 0) {
      check_name("reset", CAUSES, N_OF(CAUSES), asn_safety_reset(s, l), text(a, "expect"));
    } else if (strcmp(what, "trip") == 0) {
      int cause = code_of(CAUSES, N_OF(CAUSES), text(a, "cause"));
      int got = asn_safety_trip(s, t_us, (uint8_t)cause);
      if ((double)got != member(a, "expect"))
        fail("trip returned", (double)got, member(a, "expect"));
    } else {
      printf("FAIL %s tick %d: unknown action \"%s\"\n", where_scenario, where_tick, what);
      ++failures_in_check;
    }
  }
}

/* One scenario; adds its ticks to *passed / *failed. */
static void run_scenario(const cJSON *scn, int *passed, int *failed) {
  const cJSON *tick;
  asn_safety s;
  asn_limits l = read_limits(cJSON_GetObjectItemCaseSensitive(scn, "limits"));
  int k = 0;
  where_scenario = text(scn, "name");
  asn_safety_init(&s);
  where_tick = -1;
  if (asn_limits_check(&l) != 0) {
    printf("FAIL %s: its limits are refused (field %d)\n", where_scenario, asn_limits_check(&l));
    ++*failed;
    return;
  }
  cJSON_ArrayForEach(tick, cJSON_GetObjectItemCaseSensitive(scn, "ticks")) {
    asn_event ev;
    const cJSON *want_ev = cJSON_GetObjectItemCaseSensitive(tick, "event");
    const cJSON *heat = cJSON_GetObjectItemCaseSensitive(tick, "heat");
    uint64_t t_us, rx_us;
    float out;
    where_tick = k++;
    failures_in_check = 0;
    t_us = micros(member(tick, "t_s"));
    rx_us = micros(member(tick, "sample_t_s"));
    run_actions(&s, &l, cJSON_GetObjectItemCaseSensitive(tick, "actions"), t_us);
    out = asn_safety_tick(&s, &l, t_us, rx_us, (float)member(tick, "pos"),
                          (float)member(tick, "vel"), (float)member(tick, "cmd"), &ev);
    check_number("out", out, member(tick, "out"));
    check_name("state", STATES, N_OF(STATES), s.state, text(tick, "state"));
    check_name("cause", CAUSES, N_OF(CAUSES), s.cause, text(tick, "cause"));
    if (want_ev == NULL) {
      check_name("event", EVENTS, N_OF(EVENTS), ev.kind, "NONE");
    } else {
      check_name("event", EVENTS, N_OF(EVENTS), ev.kind, text(want_ev, "kind"));
      check_name("event cause", CAUSES, N_OF(CAUSES), ev.cause, text(want_ev, "cause"));
      check_number("event value", ev.value, member(want_ev, "value"));
      check_number("event limit", ev.limit, member(want_ev, "limit"));
    }
    if (heat != NULL) check_number("heat", s.thermal_e, number(heat));
    if (failures_in_check)
      ++*failed;
    else
      ++*passed;
  }
}

static void run_limits_cases(const cJSON *root, int *passed, int *failed) {
  const cJSON *c;
  int k = 0;
  where_scenario = "invalid_limits";
  cJSON_ArrayForEach(c, cJSON_GetObjectItemCaseSensitive(root, "invalid_limits")) {
    asn_limits l;
    int got;
    where_tick = k++;
    failures_in_check = 0;
    l = read_limits(cJSON_GetObjectItemCaseSensitive(c, "limits"));
    got = asn_limits_check(&l);
    if ((double)got != member(c, "index"))
      fail(text(c, "field"), (double)got, member(c, "index"));
    if (failures_in_check) ++*failed; else ++*passed;
  }
  where_scenario = "valid_limits";
  k = 0;
  cJSON_ArrayForEach(c, cJSON_GetObjectItemCaseSensitive(root, "valid_limits")) {
    asn_limits l;
    where_tick = k++;
    failures_in_check = 0;
    l = read_limits(c);
    if (asn_limits_check(&l) != 0)
      fail("asn_limits_check", (double)asn_limits_check(&l), 0.0);
    if (failures_in_check) ++*failed; else ++*passed;
  }
}

static char *read_file(const char *path) {
  FILE *fh = fopen(path, "rb");
  long n;
  char *buf;
  if (fh == NULL) return NULL;
  if (fseek(fh, 0, SEEK_END) != 0 || (n = ftell(fh)) < 0 || fseek(fh, 0, SEEK_SET) != 0) {
    fclose(fh);
    return NULL;
  }
  buf = (char *)malloc((size_t)n + 1);
  if (buf != NULL && fread(buf, 1, (size_t)n, fh) != (size_t)n) {
    free(buf);
    buf = NULL;
  }
  if (buf != NULL) buf[n] = '\0';
  fclose(fh);
  return buf;
}

int main(int argc, char **argv) {
  char *json;
  cJSON *root;
  const cJSON *scn, *tol;
  int passed = 0, failed = 0, n_scenarios = 0;
  if (argc != 2) {
    fprintf(stderr, "usage: %s safety_vectors.json\n", argv[0]);
    return 2;
  }
  json = read_file(argv[1]);
  if (json == NULL) {
    fprintf(stderr, "cannot read %s\n", argv[1]);
    return 2;
  }
  root = cJSON_Parse(json);
  free(json);
  if (root == NULL) {
    fprintf(stderr, "%s is not JSON\n", argv[1]);
    return 2;
  }
  tol = cJSON_GetObjectItemCaseSensitive(root, "tolerance");
  tol_abs = member(tol, "abs");
  tol_rel = member(tol, "rel");
  if (!(tol_abs >= 0.0 && tol_rel >= 0.0)) {
    fprintf(stderr, "%s: no tolerance\n", argv[1]);
    cJSON_Delete(root);
    return 2;
  }
  cJSON_ArrayForEach(scn, cJSON_GetObjectItemCaseSensitive(root, "scenarios")) {
    run_scenario(scn, &passed, &failed);
    ++n_scenarios;
  }
  run_limits_cases(root, &passed, &failed);
  cJSON_Delete(root);
  if (n_scenarios == 0) {
    printf("FAIL no scenarios\n");
    ++failed;
  }
  printf("%d scenarios\n", n_scenarios);
  printf("safety_vectors: %d passed, %d failed\n", passed, failed);
  return failed ? 1 : 0;
}
