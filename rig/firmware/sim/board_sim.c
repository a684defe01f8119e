// fibercal_board in simavr: the sketch's ELF on an ATmega328P at 16 MHz, with the board's
// peripherals emulated around it, so the host driver (rig/hardware/board.py) can be run against
// the real firmware without an Uno.
//
//   ADC0      the photodiode amplifier: a voltage trace "<t_s> <volts>" per line, linearly
//             interpolated at the emulated time each conversion starts (file, FIFO or "-").
//   D2..D7    three HX711s (DOUT on D2/D4/D6, SCK on D3/D5/D7), bit-banged as the datasheet
//             says: a conversion every 1/80 s, DOUT low when ready, 24 bits MSB first on SCK
//             rising edges, the 25th pulse selects channel A gain 128. Counts come from a trace
//             "<t_s> <x> <z> <tendon>" held from one line to the next; without one they are 0.
//             --no-tendon leaves D6 pulled up: the optional tendon cell is not fitted.
//   UART0     bridged to a pseudo-terminal; its slave path is the first stdout line,
//             "pty <path>". Like an Uno's DTR line, the host opening the port resets the AVR.
//   D8        the sketch's busy pin: the cycles it is high are the sample loop's work.
//
// Time on the traces and in the log is emulated seconds since the harness started (it runs on
// across resets). With --realtime the emulation is paced to the wall clock.
//
// The log (--log) has one line per event: "start <cycle>" when the UART sends '$',
// "line <cycle>" when it sends '\n', "busy <cycle> <cycles>" per high pulse of the busy pin,
// "hxread <ch> <cycle> <counts>" when the sketch has clocked out a conversion,
// "adc <cycle> <millivolts>" per conversion, "reset <cycle> <why>", and at exit
// "summary cycles=<n> busy_cycles=<n> busy_max_cycles=<n> lines=<n> dropped_bytes=<n>".
//
// Exit status: 0 when stopped by --duration-s or a signal; 1 when the AVR crashed or stopped
// running (one line on stderr says which, and when); 2 for a bad argument or file (one line
// naming it: the times must be numbers of seconds, --duration-s above 0, the others >= 0).

#define _GNU_SOURCE
#include <errno.h>
#include <fcntl.h>
#include <getopt.h>
#include <math.h>
#include <poll.h>
#include <pty.h>
#include <signal.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <termios.h>
#include <time.h>
#include <unistd.h>

#include <simavr/avr_adc.h>
#include <simavr/avr_ioport.h>
#include <simavr/avr_uart.h>
#include <simavr/sim_avr.h>
#include <simavr/sim_elf.h>

#define F_CPU_HZ 16000000UL
#define HX_PERIOD_CYCLES (F_CPU_HZ / 80)     // HX711 RATE pin high: 80 samples/s
#define HOUSEKEEP_CYCLES (F_CPU_HZ / 1000)   // pty state, pacing, scheduled events: every 1 ms
#define N_CELLS 3

static const int HX_DOUT_PIN[N_CELLS] = {2, 4, 6};  // port D
static const int HX_SCK_PIN[N_CELLS] = {3, 5, 7};   // port D
#define BUSY_PIN 0                                   // port B0 = D8

static avr_t *avr;
static volatile sig_atomic_t stop_requested = 0;
static FILE *log_file = NULL;
static int master_fd = -1;
static int host_open = 0;        // slave side open (no POLLHUP on the master)
static uint64_t epoch_cycles = 0;  // cycles before the last reset, so time runs on
static uint64_t lines = 0, dropped_bytes = 0;
static uint64_t busy_cycles = 0, busy_max_cycles = 0, busy_since = 0;
static int busy = 0;

static uint64_t now_cycles(void) { return epoch_cycles + avr->cycle; }
static double now_s(void) { return (double)now_cycles() / F_CPU_HZ; }

// ---- traces ------------------------------------------------------------------------------
typedef struct {
  FILE *f;
  int ncol;
  int eof;
  double t0, t1;        // the two lines around now
  double v0[N_CELLS], v1[N_CELLS];
  int have0, have1;
} trace_t;

static int trace_next(trace_t *tr, double *t, double *v) {
  char buf[256];
  while (fgets(buf, sizeof buf, tr->f)) {
    if (buf[0] == '#' || buf[0] == '\n') continue;
    double x[1 + N_CELLS];
    int n = sscanf(buf, "%lf %lf %lf %lf", &x[0], &x[1], &x[2], &x[3]);
    if (n < 1 + tr->ncol) {
      fprintf(stderr, "board_sim: bad trace line (want %d numbers): %s", 1 + tr->ncol, buf);
      exit(2);
    }
    *t = x[0];
    for (int i = 0; i < tr->ncol; i++) v[i] = x[1 + i];
    return 1;
  }
  return 0;
}

static void trace_open(trace_t *tr, const char *path, int ncol) {
  memset(tr, 0, sizeof *tr);
  tr->ncol = ncol;
  tr->f = strcmp(path, "-") == 0 ? stdin : fopen(path, "r");
  if (!tr->f) {
    fprintf(stderr, "board_sim: cannot open trace %s: %s\n", path, strerror(errno));
    exit(2);
  }
  tr->have0 = trace_next(tr, &tr->t0, tr->v0);
  tr->have1 = tr->have0 && trace_next(tr, &tr->t1, tr->v1);
}

// Advance so that t0 <= t < t1 where possible (reads a pipe only as far as emulated time).
static void trace_seek(trace_t *tr, double t) {
  while (tr->have1 && tr->t1 <= t) {
    tr->t0 = tr->t1;
    memcpy(tr->v0, tr->v1, sizeof tr->v0);
    tr->have1 = trace_next(tr, &tr->t1, tr->v1);
  }
}

static double trace_linear(trace_t *tr, double t, int col) {
  trace_seek(tr, t);
  if (!tr->have0) return 0.0;
  if (!tr->have1 || t <= tr->t0) return tr->v0[col];
  double a = (t - tr->t0) / (tr->t1 - tr->t0);
  return tr->v0[col] + a * (tr->v1[col] - tr->v0[col]);
}

static double trace_hold(trace_t *tr, double t, int col) {
  trace_seek(tr, t);
  return tr->have0 && t >= tr->t0 ? tr->v0[col] : 0.0;
}

static trace_t adc_trace, hx_trace;
static int have_adc_trace = 0, have_hx_trace = 0;

// ---- ADC0: the photodiode ------------------------------------------------------------------
static avr_irq_t *adc0_irq;

static void on_adc_trigger(struct avr_irq_t *irq, uint32_t value, void *param) {
  (void)irq, (void)value, (void)param;
  double volts = have_adc_trace ? trace_linear(&adc_trace, now_s(), 0) : 0.0;
  if (volts < 0) volts = 0;
  uint32_t mv = (uint32_t)lround(volts * 1000.0);
  if (log_file) fprintf(log_file, "adc %llu %u\n", (unsigned long long)now_cycles(), mv);
  avr_raise_irq(adc0_irq, mv);
}

// ---- HX711s ---------------------------------------------------------------------------------
typedef struct {
  int fitted;
  int ready;            // a conversion waits (DOUT low)
  int bit;              // bits clocked out of the current conversion
  int32_t value;        // the conversion being read (24-bit two's complement)
  int sck;
  uint64_t next_conversion;
  int pin;
  avr_irq_t *dout;
} hx711_t;

static hx711_t hx[N_CELLS];

static uint8_t dout_levels = 0;  // port D bits the HX711s drive

// Drive DOUT. simavr re-raises an input pin with its pull-up (PORT bit) on every PORT write
// unless the pin is declared externally driven: keep that declaration in step with the level.
static void hx_set_dout(hx711_t *h, int level) {
  uint8_t bit = (uint8_t)(1u << h->pin);
  dout_levels = level ? (dout_levels | bit) : (dout_levels & ~bit);
  uint8_t mask = 0;
  for (int ch = 0; ch < N_CELLS; ch++) mask |= (uint8_t)(1u << HX_DOUT_PIN[ch]);
  avr_ioport_external_t ext = {.name = 'D', .mask = mask, .value = dout_levels};
  avr_ioctl(avr, AVR_IOCTL_IOPORT_SET_EXTERNAL('D'), &ext);
  avr_raise_irq(h->dout, level ? 1 : 0);
}

static void hx_convert(int ch) {
  hx711_t *h = &hx[ch];
  double v = have_hx_trace ? trace_hold(&hx_trace, now_s(), ch) : 0.0;
  long counts = lround(v);
  if (counts > 8388607L) counts = 8388607L;  // the ADC saturates at its 24-bit range
  if (counts < -8388608L) counts = -8388608L;
  h->value = (int32_t)counts;
  h->bit = 0;
  h->ready = 1;
  hx_set_dout(h, 0);
}

static void on_sck(struct avr_irq_t *irq, uint32_t value, void *param) {
  (void)irq;
  int ch = (int)(intptr_t)param;
  hx711_t *h = &hx[ch];
  int rising = value && !h->sck;
  h->sck = value ? 1 : 0;
  if (!h->fitted || !rising || !h->ready) return;
  if (h->bit < 24) {
    uint32_t raw = (uint32_t)h->value & 0xFFFFFFu;
    hx_set_dout(h, (raw >> (23 - h->bit)) & 1u);
    h->bit++;
    if (h->bit == 24 && log_file)
      fprintf(log_file, "hxread %d %llu %d\n", ch, (unsigned long long)now_cycles(), h->value);
  } else {
    // 25th pulse: gain 128 on channel A for the next conversion; DOUT high until it is ready.
    h->ready = 0;
    hx_set_dout(h, 1);
  }
}

static void hx_reset_all(void) {
  uint64_t now = now_cycles();
  for (int ch = 0; ch < N_CELLS; ch++) {
    hx[ch].ready = 0;
    hx[ch].bit = 0;
    hx[ch].sck = 0;
    // Powered with the board: first conversion one period after (re)start, DOUT high until.
    hx[ch].next_conversion = now + HX_PERIOD_CYCLES;
    // A reset clears the PIN registers, but an IRQ only notifies on a change: drive the line
    // low then high so the port sees DOUT high again.
    hx_set_dout(&hx[ch], 0);
    hx_set_dout(&hx[ch], 1);
  }
}

static void hx_poll(uint64_t now) {
  for (int ch = 0; ch < N_CELLS; ch++) {
    if (!hx[ch].fitted) continue;
    while (now >= hx[ch].next_conversion) {
      hx[ch].next_conversion += HX_PERIOD_CYCLES;
      // A conversion being clocked out is not overwritten (the chip latches its output).
      if (!(hx[ch].ready && hx[ch].bit > 0)) hx_convert(ch);
    }
  }
}

// ---- busy pin -------------------------------------------------------------------------------
static void on_busy(struct avr_irq_t *irq, uint32_t value, void *param) {
  (void)irq, (void)param;
  uint64_t now = now_cycles();
  if (value && !busy) {
    busy = 1;
    busy_since = now;
  } else if (!value && busy) {
    busy = 0;
    uint64_t d = now - busy_since;
    if (log_file) fprintf(log_file, "busy %llu %llu\n", (unsigned long long)busy_since,
                          (unsigned long long)d);
    busy_cycles += d;
    if (d > busy_max_cycles) busy_max_cycles = d;
  }
}

// ---- UART <-> pty ---------------------------------------------------------------------------
static int noise_pending = 0;

static void on_uart_byte(struct avr_irq_t *irq, uint32_t value, void *param) {
  (void)irq, (void)param;
  uint8_t b = (uint8_t)value;
  if (b == '$' && log_file) fprintf(log_file, "start %llu\n", (unsigned long long)now_cycles());
  if (b == '\n') {
    lines++;
    if (log_file) fprintf(log_file, "line %llu\n", (unsigned long long)now_cycles());
  }
  if (!host_open) return;  // nobody listening: the bytes go nowhere, as on a real port
  if (write(master_fd, &b, 1) != 1) dropped_bytes++;
  if (b == '\n' && noise_pending) {
    // A burst of line noise between two lines: 13 bytes without '$', then a '$' line with a
    // wrong checksum (the host must count both and lose no sample).
    static const char noise[] = "\x01\x7f~~GARBAGE~~\r\n$F,1,2,3*00\r\n";
    if (write(master_fd, noise, sizeof noise - 1) < 0) dropped_bytes += sizeof noise - 1;
    noise_pending = 0;
    if (log_file) fprintf(log_file, "noise %llu\n", (unsigned long long)now_cycles());
  }
}

static int pty_slave_open(void) {
  struct pollfd p = {.fd = master_fd, .events = POLLIN};
  if (poll(&p, 1, 0) < 0) return host_open;
  if (p.revents & POLLIN) {  // the host never writes; drain so the buffer cannot fill
    char junk[256];
    while (read(master_fd, junk, sizeof junk) > 0) {
    }
  }
  return !(p.revents & POLLHUP);
}

// ---- main -----------------------------------------------------------------------------------
static void on_signal(int sig) {
  (void)sig;
  stop_requested = 1;
}

static void do_reset(const char *why) {
  uint64_t before = now_cycles();
  avr_reset(avr);
  // Some simavr versions zero the cycle counter on reset: keep emulated time running on.
  epoch_cycles = before - avr->cycle;
  hx_reset_all();
  if (log_file) fprintf(log_file, "reset %llu %s\n", (unsigned long long)before, why);
}

// A number of seconds from the command line: the whole argument a finite number, at least
// `min_s` (and above it when `strict`); otherwise one line naming the option, and exit 2.
static double seconds_arg(const char *opt, const char *arg, double min_s, int strict) {
  char *end = NULL;
  errno = 0;
  double v = strtod(arg, &end);
  if (end == arg || *end != '\0' || errno == ERANGE || !isfinite(v)) {
    fprintf(stderr, "board_sim: --%s: '%s' is not a number of seconds\n", opt, arg);
    exit(2);
  }
  if (strict ? !(v > min_s) : !(v >= min_s)) {
    fprintf(stderr, "board_sim: --%s: must be %s %g s, got %s\n", opt, strict ? ">" : ">=",
            min_s, arg);
    exit(2);
  }
  return v;
}

static void usage(void) {
  fprintf(stderr,
          "usage: board_sim FIRMWARE.elf [--adc-trace F|-] [--hx711-trace F] [--no-tendon]\n"
          "       [--log F] [--duration-s S] [--realtime] [--no-dtr-reset] [--reset-at-s S]\n"
          "       [--noise-at-s S]\n");
  exit(2);
}

int main(int argc, char **argv) {
  const char *adc_path = NULL, *hx_path = NULL, *log_path = NULL;
  double duration_s = -1, reset_at_s = -1, noise_at_s = -1;
  int realtime = 0, dtr_reset = 1, tendon = 1;
  static struct option opts[] = {
      {"adc-trace", required_argument, 0, 'a'}, {"hx711-trace", required_argument, 0, 'x'},
      {"log", required_argument, 0, 'l'},       {"duration-s", required_argument, 0, 'd'},
      {"realtime", no_argument, 0, 'r'},        {"no-dtr-reset", no_argument, 0, 'D'},
      {"reset-at-s", required_argument, 0, 'R'}, {"noise-at-s", required_argument, 0, 'n'},
      {"no-tendon", no_argument, 0, 'T'},       {0, 0, 0, 0}};
  int c;
  while ((c = getopt_long(argc, argv, "", opts, NULL)) != -1) {
    switch (c) {
      case 'a': adc_path = optarg; break;
      case 'x': hx_path = optarg; break;
      case 'l': log_path = optarg; break;
      case 'd': duration_s = seconds_arg("duration-s", optarg, 0.0, 1); break;
      case 'r': realtime = 1; break;
      case 'D': dtr_reset = 0; break;
      case 'R': reset_at_s = seconds_arg("reset-at-s", optarg, 0.0, 0); break;
      case 'n': noise_at_s = seconds_arg("noise-at-s", optarg, 0.0, 0); break;
      case 'T': tendon = 0; break;
      default: usage();
    }
  }
  if (optind != argc - 1) usage();
  const char *elf = argv[optind];

  elf_firmware_t fw;
  memset(&fw, 0, sizeof fw);
  if (elf_read_firmware(elf, &fw) != 0) {
    fprintf(stderr, "board_sim: cannot read firmware %s\n", elf);
    return 2;
  }
  avr = avr_make_mcu_by_name("atmega328p");
  if (!avr) {
    fprintf(stderr, "board_sim: simavr has no atmega328p\n");
    return 2;
  }
  avr_init(avr);
  avr->log = LOG_ERROR;
  avr_load_firmware(avr, &fw);
  avr->frequency = F_CPU_HZ;  // the Uno's 16 MHz, whatever the ELF says
  avr->vcc = avr->avcc = avr->aref = 5000;  // USB-powered Uno: AVCC = 5 V is the ADC reference

  if (log_path && !(log_file = fopen(log_path, "w"))) {
    fprintf(stderr, "board_sim: cannot write %s: %s\n", log_path, strerror(errno));
    return 2;
  }
  if (log_file) setvbuf(log_file, NULL, _IOLBF, 0);  // readable while the harness runs
  if (adc_path) trace_open(&adc_trace, adc_path, 1), have_adc_trace = 1;
  if (hx_path) trace_open(&hx_trace, hx_path, N_CELLS), have_hx_trace = 1;

  // The UART: our own bridge, without simavr's console echo and poll-sleep.
  uint32_t flags = 0;
  avr_ioctl(avr, AVR_IOCTL_UART_GET_FLAGS('0'), &flags);
  flags &= ~(AVR_UART_FLAG_STDIO | AVR_UART_FLAG_POLL_SLEEP);
  avr_ioctl(avr, AVR_IOCTL_UART_SET_FLAGS('0'), &flags);
  avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_OUTPUT),
                          on_uart_byte, NULL);

  adc0_irq = avr_io_getirq(avr, AVR_IOCTL_ADC_GETIRQ, ADC_IRQ_ADC0);
  avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_ADC_GETIRQ, ADC_IRQ_OUT_TRIGGER),
                          on_adc_trigger, NULL);
  for (int ch = 0; ch < N_CELLS; ch++) {
    hx[ch].fitted = ch < 2 || tendon;
    hx[ch].pin = HX_DOUT_PIN[ch];
    hx[ch].dout = avr_io_getirq(avr, AVR_IOCTL_IOPORT_GETIRQ('D'), HX_DOUT_PIN[ch]);
    avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_IOPORT_GETIRQ('D'), HX_SCK_PIN[ch]),
                            on_sck, (void *)(intptr_t)ch);
  }
  avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_IOPORT_GETIRQ('B'), BUSY_PIN), on_busy,
                          NULL);
  hx_reset_all();

  int slave_fd;
  char slave_name[256];
  if (openpty(&master_fd, &slave_fd, slave_name, NULL, NULL) != 0) {
    fprintf(stderr, "board_sim: openpty: %s\n", strerror(errno));
    return 2;
  }
  struct termios tio;
  tcgetattr(slave_fd, &tio);
  cfmakeraw(&tio);
  tcsetattr(slave_fd, TCSANOW, &tio);
  close(slave_fd);  // from now on POLLHUP on the master means "no host has the port open"
  fcntl(master_fd, F_SETFL, fcntl(master_fd, F_GETFL) | O_NONBLOCK);
  printf("pty %s\n", slave_name);
  fflush(stdout);

  signal(SIGTERM, on_signal);
  signal(SIGINT, on_signal);
  signal(SIGPIPE, SIG_IGN);
  struct timespec wall0;
  clock_gettime(CLOCK_MONOTONIC, &wall0);
  uint64_t next_housekeeping = 0;
  const char *stopped_by = "signal";
  while (!stop_requested) {
    int state = avr_run(avr);
    if (state == cpu_Done || state == cpu_Crashed) {
      stopped_by = state == cpu_Done ? "firmware-done" : "firmware-crashed";
      break;
    }
    uint64_t now = now_cycles();
    hx_poll(now);
    if (now < next_housekeeping) continue;
    next_housekeeping = now + HOUSEKEEP_CYCLES;
    double t = (double)now / F_CPU_HZ;
    if (duration_s >= 0 && t >= duration_s) {
      stopped_by = "duration";
      break;
    }
    int open_now = pty_slave_open();
    if (open_now && !host_open && dtr_reset) {
      host_open = 1;
      do_reset("dtr");  // opening the port pulses DTR, which resets an Uno
      continue;
    }
    host_open = open_now;
    if (reset_at_s >= 0 && t >= reset_at_s) {
      reset_at_s = -1;
      do_reset("scheduled");
    }
    if (noise_at_s >= 0 && t >= noise_at_s && host_open) {
      noise_at_s = -1;
      noise_pending = 1;  // sent after the next '\n', so no line of the board is cut
    }
    if (realtime) {
      struct timespec w;
      clock_gettime(CLOCK_MONOTONIC, &w);
      double wall = (double)(w.tv_sec - wall0.tv_sec) + 1e-9 * (double)(w.tv_nsec - wall0.tv_nsec);
      if (t > wall) {
        double d = t - wall;
        struct timespec s = {(time_t)d, (long)((d - (double)(time_t)d) * 1e9)};
        nanosleep(&s, NULL);
      }
    }
  }
  if (busy) on_busy(NULL, 0, NULL);
  if (log_file) {
    fprintf(log_file, "summary cycles=%llu busy_cycles=%llu busy_max_cycles=%llu lines=%llu "
            "dropped_bytes=%llu stopped_by=%s\n",
            (unsigned long long)now_cycles(), (unsigned long long)busy_cycles,
            (unsigned long long)busy_max_cycles, (unsigned long long)lines,
            (unsigned long long)dropped_bytes, stopped_by);
    fclose(log_file);
  }
  close(master_fd);  // the host now reads EOF/EIO, as when the USB cable is pulled
  // A board that stops running its sketch is a failure, whatever the host saw until then.
  int crashed = strcmp(stopped_by, "firmware-crashed") == 0;
  int failed = crashed || strcmp(stopped_by, "firmware-done") == 0;
  if (failed)
    fprintf(stderr, "board_sim: the AVR %s at %.6f s (cycle %llu)\n",
            crashed ? "crashed" : "stopped running (asleep with interrupts off)", now_s(),
            (unsigned long long)now_cycles());
  avr_terminate(avr);
  return failed ? 1 : 0;
}
