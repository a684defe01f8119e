// fibercal sensor board: photodiode (A0) + three HX711 load cells (fingertip x, z and the
// tendon) -> the line protocol of ../PROTOCOL.md, section 1. Arduino Uno, 115200 baud.
// Built by `make firmware` (arduino-mk) and run in simavr by rig/firmware/sim/; keep it in step
// with PROTOCOL.md and rig/hardware/board.py.
//
// Constants below duplicate configs/rig/common.yaml (board.firmware_version, board.rate_hz,
// board.moving_average_n); the hello line reports them and the host checks them.

#include <Arduino.h>

#ifndef FW_VERSION
#define FW_VERSION "2.0.0"
#endif
const unsigned long RATE_HZ = 200;          // board.rate_hz
const uint8_t AVG_N = 4;                    // board.moving_average_n
const unsigned long PERIOD_US = 1000000UL / RATE_HZ;
const uint8_t PHOTODIODE_PIN = A0;
// High while the loop works (HX711 reads, a sample); low while it waits for the next sample.
// A scope on it (or the emulator, rig/firmware/sim/) shows the share of the period used.
const uint8_t BUSY_PIN = 8;

// HX711 wiring (DOUT, SCK) per channel: 0 fingertip x, 1 fingertip z, 2 tendon (optional).
const uint8_t N_CELLS = 3;
const uint8_t HX_DOUT[N_CELLS] = {2, 4, 6};
const uint8_t HX_SCK[N_CELLS] = {3, 5, 7};
// Counts to millinewtons as an exact integer ratio (mN = counts * NUM / 10000, truncated):
// 0.0238 mN/count for a 5 kg cell at gain 128 (assumed; calibrate with reference weights).
// The sign makes pressing into the fingertip, and pulling the tendon, positive.
const long HX_MN_NUM[N_CELLS] = {238, 238, 238};
const long HX_MN_DEN = 10000;
// Tared counts are saturated here so counts * NUM stays inside 32 bits (238 * 2^23 < 2^31).
const long HX_MAX_COUNTS = 8388607L;
const uint8_t TARE_READINGS = 16;
// An HX711 converts at 80 Hz: no conversion within this long means the cell is not fitted.
const unsigned long HX_ABSENT_MS = 200;

uint16_t ring[AVG_N];
uint8_t ringIndex = 0;
uint32_t ringSum = 0;
uint16_t seq = 0;
unsigned long nextDueUs = 0;
long hxOffset[N_CELLS] = {0, 0, 0};
long forceMilliN[N_CELLS] = {0, 0, 0};
uint8_t cellsFitted = 0;  // bit i set: channel i answered at boot

// Read one 24-bit HX711 conversion (channel A, gain 128: 25 clock pulses). Call only when
// DOUT is low (conversion ready), so it never waits; takes about 60 us.
long hxReadRaw(uint8_t ch) {
  unsigned long value = 0;
  noInterrupts();  // SCK high for > 60 us would power the HX711 down
  for (uint8_t i = 0; i < 24; i++) {
    digitalWrite(HX_SCK[ch], HIGH);
    delayMicroseconds(1);
    value = (value << 1) | digitalRead(HX_DOUT[ch]);
    digitalWrite(HX_SCK[ch], LOW);
    delayMicroseconds(1);
  }
  digitalWrite(HX_SCK[ch], HIGH);  // 25th pulse selects channel A, gain 128 for the next one
  delayMicroseconds(1);
  digitalWrite(HX_SCK[ch], LOW);
  interrupts();
  if (value & 0x800000UL) value |= 0xFF000000UL;  // sign-extend 24 -> 32 bits
  return (long)value;
}

bool hxReady(uint8_t ch) { return digitalRead(HX_DOUT[ch]) == LOW; }

long countsToMilliN(uint8_t ch, long counts) {
  if (counts > HX_MAX_COUNTS) counts = HX_MAX_COUNTS;
  if (counts < -HX_MAX_COUNTS) counts = -HX_MAX_COUNTS;
  return counts * HX_MN_NUM[ch] / HX_MN_DEN;  // C division truncates toward zero
}

bool waitReady(uint8_t ch) {
  unsigned long t0 = millis();
  while (!hxReady(ch)) {
    if (millis() - t0 >= HX_ABSENT_MS) return false;
  }
  return true;
}

void tare() {
  for (uint8_t ch = 0; ch < N_CELLS; ch++) {
    long sum = 0;  // 16 x 24-bit readings fit in 32 bits
    uint8_t n = 0;
    for (; n < TARE_READINGS; n++) {
      if (!waitReady(ch)) break;
      sum += hxReadRaw(ch);
    }
    if (n == TARE_READINGS) {
      hxOffset[ch] = sum / TARE_READINGS;
      cellsFitted |= (uint8_t)(1 << ch);
    }
  }
}

// Print "$<payload>*HH\r\n" with HH the XOR of the payload bytes.
void sendLine(const char *payload) {
  uint8_t x = 0;
  for (const char *p = payload; *p; p++) x ^= (uint8_t)*p;
  char tail[6];
  snprintf(tail, sizeof(tail), "*%02X\r\n", x);
  Serial.write('$');
  Serial.print(payload);
  Serial.print(tail);
}

void setup() {
  Serial.begin(115200);
  pinMode(BUSY_PIN, OUTPUT);
  digitalWrite(BUSY_PIN, LOW);
  for (uint8_t ch = 0; ch < N_CELLS; ch++) {
    // Pulled up: an unfitted cell reads "converting" forever instead of floating.
    pinMode(HX_DOUT[ch], INPUT_PULLUP);
    pinMode(HX_SCK[ch], OUTPUT);
    digitalWrite(HX_SCK[ch], LOW);
  }
  uint16_t first = analogRead(PHOTODIODE_PIN);
  for (uint8_t i = 0; i < AVG_N; i++) ring[i] = first;
  ringSum = (uint32_t)first * AVG_N;
  tare();
  char hello[48];
  snprintf(hello, sizeof(hello), "H,fibercal_board,%s,%lu,%u,%u", FW_VERSION, RATE_HZ,
           (unsigned)AVG_N, (unsigned)cellsFitted);
  sendLine(hello);
  nextDueUs = micros() + PERIOD_US;
}

void loop() {
  // Load cells convert at 80 Hz; take a conversion whenever one is ready, between samples.
  for (uint8_t ch = 0; ch < N_CELLS; ch++) {
    if ((cellsFitted & (1 << ch)) && hxReady(ch)) {
      digitalWrite(BUSY_PIN, HIGH);
      forceMilliN[ch] = countsToMilliN(ch, hxReadRaw(ch) - hxOffset[ch]);
      digitalWrite(BUSY_PIN, LOW);
    }
  }
  unsigned long now = micros();
  if ((long)(now - nextDueUs) < 0) return;  // wrap-safe: not due yet
  digitalWrite(BUSY_PIN, HIGH);
  nextDueUs += PERIOD_US;
  if ((long)(now - nextDueUs) > (long)PERIOD_US) nextDueUs = now + PERIOD_US;  // fell behind

  unsigned long t = micros();
  uint16_t raw = analogRead(PHOTODIODE_PIN);
  ringSum = ringSum - ring[ringIndex] + raw;
  ring[ringIndex] = raw;
  ringIndex = (ringIndex + 1) % AVG_N;
  uint16_t adc = (uint16_t)((ringSum + AVG_N / 2) / AVG_N);

  char payload[64];
  snprintf(payload, sizeof(payload), "F,%u,%lu,%u,%ld,%ld,%ld", seq, t, adc, forceMilliN[0],
           forceMilliN[1], forceMilliN[2]);
  sendLine(payload);
  seq++;  // uint16: wraps 65535 -> 0, as PROTOCOL.md says
  digitalWrite(BUSY_PIN, LOW);
}
