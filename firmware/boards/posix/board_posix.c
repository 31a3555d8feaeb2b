/* The posix board: the firmware as a host process, on a pseudo-terminal, driving the joint
 * plant (firmware/plant) in real time. The host opens the pty's slave as it would open a
 * microcontroller's /dev/ttyACM0:
 *
 *   asneeded-fw-posix [--dof elbow] [--rate-hz 1000] [--host-timeout-s 0.1]
 *                     [--fade-time-s 0.2] [--thermal-continuous-nm inf]
 *                     [--thermal-capacity-nm2s inf] [--log FILE] [--seconds S]
 *
 * prints "port: /dev/pts/N" and then "origin_us: T" (CLOCK_MONOTONIC, µs, at firmware time 0)
 * on stdout, and runs asn_device_run() until SIGTERM, SIGINT or --seconds: then the motor
 * goes to zero, the log is flushed, the counters go to stderr, and it exits 0. Bad options:
 * a message on stderr, exit 2.
 *
 * The HAL:
 * - clock: CLOCK_MONOTONIC, µs since start;
 * - idle: pselect() on the pty's master until the last SPIN_US before the deadline (or a byte
 *   from the host), then a busy wait;
 * - serial: the master, non-blocking both ways. When the host does not read and the pty is
 *   full, what does not fit is dropped and counted, as an overflowing UART drops bytes: the
 *   loop never blocks. A frame cut short makes the next one start with 0x00 (sect. 1), so the
 *   host loses only that frame;
 * - motor: the plant's torque (the plant advanced to now first);
 * - encoder: the plant's angle, advanced to now, as a whole count of 2 pi / counts_per_rev;
 * - adc: 0 (no FSR, no EMG);
 * - scheduling: SCHED_FIFO at priority 10 where the OS permits it, as a firmware owns its
 *   core (the counters at exit say whether it was granted);
 * - log (--log FILE): one line per tick and DOF, "t_us dof output_nm state cause", buffered
 *   and written out at least every LOG_FLUSH_US and at exit.
 *
 * Reset on open: the master is in packet mode (TIOCPKT), so a host's flush of its input (as
 * pyserial does on opening the port) shows as a control packet with TIOCPKT_FLUSHREAD. The
 * board then behaves like one whose DTR resets it (an Uno): output is dropped, the motor goes
 * to zero, it "boots" for BOOT_US ignoring the host, and starts again with asn_device_init()
 * (safe state, link down, nothing latched, the default configuration, 0x00 and HELLO). The
 * joint (the plant) goes on moving under gravity meanwhile; the motor's i2t heat is forgotten,
 * as a real board's RAM forgets it. The slave stays open in this process (without a lock, so
 * the host's exclusive open works), so the pty does not hang up when a host closes it.
 */
#define _XOPEN_SOURCE 700 /* posix_openpt, grantpt, pselect */
#define _DEFAULT_SOURCE   /* TIOCPKT (Linux, BSD) */

#include <errno.h>
#include <fcntl.h>
#include <math.h>
#include <sched.h>
#include <signal.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/ioctl.h>
#include <sys/select.h>
#include <termios.h>
#include <time.h>
#include <unistd.h>

#include "asn_device.h"
#include "asn_hal.h"
#include "asn_elbow_board.h"
#include "asn_plant.h"

#define PROG "asneeded-fw-posix"
#define SPIN_US 200u          /* the busy-waited end of a wait, µs */
#define LOG_FLUSH_US 100000u  /* the log reaches its file at least this often, µs */
#define BOOT_US 20000u        /* the "boot" after a host opens the port, µs */
#define READ_CHUNK 512u
#define REALTIME_PRIORITY 10  /* SCHED_FIFO, as the host's TICK_PRIORITY */

static asn_device s_dev;
static asn_board s_board;
static asn_plant s_plant;
static struct timespec s_t0;
static int s_master = -1, s_slave = -1;
static int s_packet;                  /* TIOCPKT is on */
static volatile sig_atomic_t s_stop;  /* SIGTERM or SIGINT */
static uint64_t s_end_us;             /* --seconds (0: none) */
static int s_opened;                  /* a host opened the port: reboot at the next idle */
static int s_resync;                  /* the last frame was cut short */
static FILE *s_log;
static uint64_t s_log_flushed_us;
static asn_counters s_before;         /* the counters of the runs before the last reboot */
static unsigned long s_tx_dropped_frames, s_tx_dropped_bytes, s_host_opens;
static int s_realtime;                /* SCHED_FIFO was granted */

/* ------------------------------------------------------------------ the HAL */

uint64_t asn_hal_micros(void) {
  struct timespec t;
  int64_t us;
  clock_gettime(CLOCK_MONOTONIC, &t);
  us = ((int64_t)t.tv_sec - (int64_t)s_t0.tv_sec) * 1000000 +
       ((int64_t)t.tv_nsec - (int64_t)s_t0.tv_nsec) / 1000;
  return us > 0 ? (uint64_t)us : 0u;
}

size_t asn_hal_serial_read(uint8_t *buf, size_t cap) {
  uint8_t pkt[READ_CHUNK + 1u];
  size_t want = cap < READ_CHUNK ? cap : READ_CHUNK;
  ssize_t r;
  if (s_opened || want == 0u) return 0; /* rebooting: nothing is read until then */
  r = read(s_master, pkt, s_packet ? want + 1u : want);
  if (r <= 0) return 0; /* EAGAIN: nothing there */
  if (!s_packet) {
    memcpy(buf, pkt, (size_t)r);
    return (size_t)r;
  }
#ifdef TIOCPKT
  if (pkt[0] != TIOCPKT_DATA) { /* a control packet */
    if (pkt[0] & TIOCPKT_FLUSHREAD) s_opened = 1; /* the host flushed its input: it opened */
    return 0;
  }
#endif
  memcpy(buf, pkt + 1, (size_t)r - 1u);
  return (size_t)r - 1u;
}

void asn_hal_serial_write(const uint8_t *p, size_t n) {
  ssize_t w;
  if (s_opened) { /* a reboot is due: the old session's output is stale */
    s_tx_dropped_frames++;
    s_tx_dropped_bytes += (unsigned long)n;
    return;
  }
  if (s_resync) { /* cut off the partial frame the host holds (sect. 1) */
    static const uint8_t zero = 0x00;
    if (write(s_master, &zero, 1) != 1) {
      s_tx_dropped_frames++;
      s_tx_dropped_bytes += (unsigned long)n;
      return;
    }
    s_resync = 0;
  }
  w = write(s_master, p, n);
  if (w == (ssize_t)n) return;
  if (w < 0) w = 0;
  s_tx_dropped_frames++;
  s_tx_dropped_bytes += (unsigned long)(n - (size_t)w);
  if (w > 0) s_resync = 1;
}

void asn_hal_motor(uint8_t dof, float command) {
  if (dof == 0u) asn_plant_command(&s_plant, asn_hal_micros(), command);
}

int32_t asn_hal_encoder(uint8_t dof) {
  return dof == 0u
             ? asn_plant_encoder(&s_plant, asn_hal_micros(), s_board.encoder_counts_per_rev[0])
             : 0;
}

uint16_t asn_hal_adc(uint8_t channel) {
  (void)channel;
  return 0;
}

static void flush_log(uint64_t now) {
  if (s_log != NULL) fflush(s_log);
  s_log_flushed_us = now;
}

void asn_hal_log_tick(uint64_t t_us, uint8_t dof, float output, uint8_t state, uint8_t cause) {
  if (s_log == NULL) return;
  fprintf(s_log, "%llu %u %.9g %u %u\n", (unsigned long long)t_us, (unsigned)dof,
          (double)output, (unsigned)state, (unsigned)cause);
  if (t_us - s_log_flushed_us >= LOG_FLUSH_US) flush_log(t_us);
}

static void shutdown_and_exit(void) {
  const asn_counters *c = &s_dev.counters;
  asn_hal_motor(0, 0.0f); /* the motor off first */
  flush_log(asn_hal_micros());
  if (s_log != NULL) fclose(s_log);
  fprintf(stderr,
          PROG ": ticks %lu late %lu missed %lu frames_in %lu bad_frames %lu frames_out %lu "
               "tx_dropped_frames %lu tx_dropped_bytes %lu host_opens %lu realtime %s\n",
          (unsigned long)(s_before.ticks + c->ticks),
          (unsigned long)(s_before.late_ticks + c->late_ticks),
          (unsigned long)(s_before.missed_ticks + c->missed_ticks),
          (unsigned long)(s_before.frames_in + c->frames_in),
          (unsigned long)(s_before.bad_frames + c->bad_frames),
          (unsigned long)(s_before.frames_out + c->frames_out), s_tx_dropped_frames,
          s_tx_dropped_bytes, s_host_opens, s_realtime ? "yes" : "no");
  exit(0);
}

static void check_stop(void) {
  if (s_stop || (s_end_us != 0u && asn_hal_micros() >= s_end_us)) shutdown_and_exit();
}

/* Wait for input on the master for at most wait_us (0: just look); 1 if some arrived. */
static int wait_input(uint64_t wait_us) {
  fd_set rd;
  struct timespec ts;
  FD_ZERO(&rd);
  FD_SET(s_master, &rd);
  ts.tv_sec = (time_t)(wait_us / 1000000u);
  ts.tv_nsec = (long)(wait_us % 1000000u) * 1000L;
  return pselect(s_master + 1, &rd, NULL, NULL, &ts, NULL) > 0;
}

/* A host opened the port: the board resets (see the top of the file). */
static void reboot(void) {
  uint64_t until;
  uint8_t junk[READ_CHUNK + 1u];
  s_host_opens++;
  asn_hal_motor(0, 0.0f);
  until = asn_hal_micros() + BOOT_US;
  while (asn_hal_micros() < until) { /* booting: deaf to the host */
    check_stop();
    (void)wait_input(until - asn_hal_micros());
    while (read(s_master, junk, sizeof junk) > 0) {
    }
  }
  s_before.ticks += s_dev.counters.ticks;
  s_before.late_ticks += s_dev.counters.late_ticks;
  s_before.missed_ticks += s_dev.counters.missed_ticks;
  s_before.frames_in += s_dev.counters.frames_in;
  s_before.bad_frames += s_dev.counters.bad_frames;
  s_before.frames_out += s_dev.counters.frames_out;
  s_opened = 0;
  s_resync = 0;
  asn_device_init(&s_dev, &s_board); /* 0x00 and HELLO */
}

void asn_hal_idle_until(uint64_t t_us) {
  for (;;) {
    uint64_t now, left, wait;
    check_stop();
    if (s_opened) {
      reboot();
      return;
    }
    now = asn_hal_micros();
    if (now - s_log_flushed_us >= LOG_FLUSH_US) flush_log(now);
    if (now >= t_us) return;
    left = t_us - now;
    if (left <= SPIN_US) {
      while (asn_hal_micros() < t_us) {
      }
      return;
    }
    wait = left - SPIN_US;
    if (wait > LOG_FLUSH_US) wait = LOG_FLUSH_US;
    if (wait_input(wait)) return; /* a byte from the host: poll it now */
  }
}

/* ------------------------------------------------------------------ the pty */

static int open_pty(void) {
  struct termios tio;
  const char *name;
  int on = 1, flags;
  s_master = posix_openpt(O_RDWR | O_NOCTTY);
  if (s_master < 0 || grantpt(s_master) != 0 || unlockpt(s_master) != 0) return -1;
  name = ptsname(s_master);
  if (name == NULL) return -1;
  s_slave = open(name, O_RDWR | O_NOCTTY); /* held open: no hang-up when a host closes it */
  if (s_slave < 0) return -1;
  if (tcgetattr(s_slave, &tio) == 0) { /* raw: no echo, no line editing, 8 bits (cfmakeraw) */
    tio.c_iflag &= (tcflag_t) ~(IGNBRK | BRKINT | PARMRK | ISTRIP | INLCR | IGNCR | ICRNL | IXON);
    tio.c_oflag &= (tcflag_t)~OPOST;
    tio.c_lflag &= (tcflag_t) ~(ECHO | ECHONL | ICANON | ISIG | IEXTEN);
    tio.c_cflag &= (tcflag_t) ~(CSIZE | PARENB);
    tio.c_cflag |= CS8;
    tio.c_cc[VMIN] = 1;
    tio.c_cc[VTIME] = 0;
    (void)tcsetattr(s_slave, TCSANOW, &tio);
  }
#ifdef TIOCPKT
  if (ioctl(s_master, TIOCPKT, &on) == 0) s_packet = 1;
#else
  (void)on;
#endif
  flags = fcntl(s_master, F_GETFL);
  if (flags < 0 || fcntl(s_master, F_SETFL, flags | O_NONBLOCK) != 0) return -1;
  printf("port: %s\n", name);
  return 0;
}

/* ------------------------------------------------------------------ options */

static void usage(FILE *f) {
  fprintf(f,
          "usage: " PROG " [--dof elbow] [--rate-hz HZ] [--host-timeout-s S] [--fade-time-s S]\n"
          "       [--thermal-continuous-nm NM|inf] [--thermal-capacity-nm2s Q|inf] [--log FILE]\n"
          "       [--seconds S]\n"
          "The asneeded reference firmware on a pseudo-terminal, driving a simulated joint.\n"
          "  --dof NAME                 the joint: elbow (the MAHI Exo-II's, as the emulator's)\n"
          "  --rate-hz HZ               sample rate at reset, 1 to 10000 (default 1000)\n"
          "  --host-timeout-s S         host timeout at reset, 0.005 to 10 (default 0.1)\n"
          "  --fade-time-s S            linear fade to zero on a fault, 0 to 10 (default 0.2)\n"
          "  --thermal-continuous-nm NM the motor's continuous torque, > 0 or inf (default: off)\n"
          "  --thermal-capacity-nm2s Q  its i2t heat capacity, > 0 or inf (default inf: off)\n"
          "  --log FILE                 one line per tick: t_us dof output_nm state cause\n"
          "  --seconds S                exit after S seconds (default: run until SIGTERM)\n");
}

static void die(const char *opt, const char *what, const char *got) {
  fprintf(stderr, PROG ": %s %s, got '%s' (see --help)\n", opt, what, got);
  exit(2);
}

static void die_plain(const char *what, const char *arg) {
  fprintf(stderr, PROG ": %s %s (see --help)\n", what, arg);
  exit(2);
}

/* A number within [lo, hi] (inf allowed when inf_ok). */
static double number(const char *opt, const char *text, double lo, double hi, int lo_open,
                     int inf_ok, const char *what) {
  char *end;
  double v;
  errno = 0;
  v = strtod(text, &end);
  if (end == text || *end != '\0' || errno == ERANGE || isnan(v)) die(opt, what, text);
  if (isinf(v)) {
    if (inf_ok && v > 0.0) return v;
    die(opt, what, text);
  }
  if (v < lo || v > hi || (lo_open && v <= lo)) die(opt, what, text);
  return v;
}

static void elbow_board(void) {
  /* the elbow the plant simulates (plant/asn_elbow_board.c), at the emulator's default rate and
   * within its bound */
  asn_elbow_board(&s_board, "asneeded-posix-elbow", "asneeded-fw-0.1.0+posix", 1000u, 10000u);
}

static void parse(int argc, char **argv, double *seconds, const char **log_path) {
  for (int i = 1; i < argc; i++) {
    const char *arg = argv[i], *val = NULL, *eq = strchr(arg, '=');
    char opt[64];
    if (strcmp(arg, "--help") == 0 || strcmp(arg, "-h") == 0) {
      usage(stdout);
      exit(0);
    }
    if (strncmp(arg, "--", 2) != 0) die_plain("unexpected argument", arg);
    if (eq != NULL) {
      size_t n = (size_t)(eq - arg);
      if (n >= sizeof opt) die_plain("unknown option", arg);
      memcpy(opt, arg, n);
      opt[n] = '\0';
      val = eq + 1;
    } else {
      if (strlen(arg) >= sizeof opt) die_plain("unknown option", arg);
      strcpy(opt, arg);
      if (i + 1 < argc) val = argv[++i];
    }
#define IS(name) (strcmp(opt, name) == 0)
    if (!IS("--dof") && !IS("--rate-hz") && !IS("--host-timeout-s") && !IS("--fade-time-s") &&
        !IS("--thermal-continuous-nm") && !IS("--thermal-capacity-nm2s") && !IS("--log") &&
        !IS("--seconds"))
      die_plain("unknown option", opt);
    if (val == NULL) die_plain("a value is missing after", opt);
    if (IS("--dof")) {
      if (strcmp(val, "elbow") != 0) die(opt, "must be elbow (the one joint this board has)", val);
    } else if (IS("--rate-hz")) {
      static const char *hz = "must be a whole number of Hz from 1 to 10000";
      double v = number(opt, val, 1.0, 10000.0, 0, 0, hz);
      if (v != floor(v)) die(opt, hz, val);
      s_board.rate_hz = (uint16_t)v;
    } else if (IS("--host-timeout-s")) {
      s_board.host_timeout_s =
          (float)number(opt, val, 0.005, 10.0, 0, 0, "must be from 0.005 to 10 s");
    } else if (IS("--fade-time-s")) {
      s_board.fade_time_s = (float)number(opt, val, 0.0, 10.0, 0, 0, "must be from 0 to 10 s");
    } else if (IS("--thermal-continuous-nm")) {
      s_board.thermal_continuous_nm =
          (float)number(opt, val, 0.0, 1e6, 1, 1, "must be > 0 N m, or inf (off)");
    } else if (IS("--thermal-capacity-nm2s")) {
      s_board.thermal_capacity_nm2s =
          (float)number(opt, val, 0.0, 1e9, 1, 1, "must be > 0 N^2 m^2 s, or inf (off)");
    } else if (IS("--seconds")) {
      *seconds = number(opt, val, 0.0, 1e7, 1, 0, "must be a number of seconds > 0");
    } else {
      if (*val == '\0') die_plain("a file name is missing after", opt);
      *log_path = val;
    }
#undef IS
  }
}

static void on_signal(int sig) {
  (void)sig;
  s_stop = 1;
}

int main(int argc, char **argv) {
  double seconds = 0.0;
  const char *log_path = NULL;
  struct sigaction sa;
  elbow_board();
  parse(argc, argv, &seconds, &log_path);
  if (log_path != NULL) {
    s_log = fopen(log_path, "w");
    if (s_log == NULL) {
      fprintf(stderr, PROG ": cannot write the log %s: %s\n", log_path, strerror(errno));
      return 2;
    }
    setvbuf(s_log, NULL, _IOFBF, 1 << 20);
  }
  memset(&sa, 0, sizeof sa);
  sa.sa_handler = on_signal;
  sigemptyset(&sa.sa_mask);
  sigaction(SIGTERM, &sa, NULL);
  sigaction(SIGINT, &sa, NULL);
  signal(SIGPIPE, SIG_IGN);
  /* a firmware's loop owns its core: SCHED_FIFO where permitted (root, CAP_SYS_NICE or an
   * rtprio limit), at the host tick loop's priority (src/asneeded/_priority.py), else normal */
  {
    struct sched_param sp;
    memset(&sp, 0, sizeof sp);
    sp.sched_priority = REALTIME_PRIORITY;
    s_realtime = sched_setscheduler(0, SCHED_FIFO, &sp) == 0;
  }
  clock_gettime(CLOCK_MONOTONIC, &s_t0);
  if (open_pty() != 0) {
    fprintf(stderr, PROG ": cannot open a pseudo-terminal: %s\n", strerror(errno));
    return 1;
  }
  /* CLOCK_MONOTONIC at firmware time 0, µs: a test maps its own clock onto the log's */
  printf("origin_us: %lld\n",
         (long long)s_t0.tv_sec * 1000000LL + (long long)(s_t0.tv_nsec / 1000));
  fflush(stdout);
  if (seconds > 0.0) s_end_us = (uint64_t)(seconds * 1e6);
  asn_plant_params p = asn_plant_elbow();
  asn_plant_init(&s_plant, &p, 0.0f, 0u); /* the forearm hangs at rest */
  asn_device_init(&s_dev, &s_board);
  asn_device_run(&s_dev); /* never returns: the HAL exits */
  return 0;
}
