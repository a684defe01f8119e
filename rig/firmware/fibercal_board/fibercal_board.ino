// fibercal sensor board: photodiode (A0) + two HX711 load cells -> the line protocol of
// ../PROTOCOL.md, section 1. Arduino Uno, 115200 baud. Not compiled in CI; keep it in step with
// PROTOCOL.md and rig/hardware/board.py.
//
// Constants below duplicate configs/rig/common.yaml (board.rate_hz, board.moving_average_n);
// the hello line reports them and the host warns when they disagree.

#include <Arduino.h>

#define FW_VERSION "1.0.0"
const unsigned long RATE_HZ = 200;          // board.rate_hz
const uint8_t AVG_N = 4;                    // board.moving_average_n
const unsigned long PERIOD_US = 1000000UL / RATE_HZ;
const uint8_t PHOTODIODE_PIN = A0;

// HX711 wiring (DOUT, SCK) per channel, and the calibration from counts to millinewtons
// (measured with reference weights; the sign makes pressing into the fingertip positive).
const uint8_t HX_DOUT[2] = {2, 4};
const uint8_t HX_SCK[2] = {3, 5};
const float HX_MN_PER_COUNT[2] = {0.0238f, 0.0238f};  // assumed 5 kg cell, gain 128; calibrate
const uint8_t TARE_READINGS = 16;

uint16_t ring[AVG_N];
uint8_t ringIndex = 0;
uint32_t ringSum = 0;
uint16_t seq = 0;
unsigned long nextDueUs = 0;
long hxOffset[2] = {0, 0};
long forceMilliN[2] = {0, 0};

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

void tare() {
  for (uint8_t ch = 0; ch < 2; ch++) {
    long sum = 0;  // 16 x 24-bit readings fit in 32 bits
    for (uint8_t i = 0; i < TARE_READINGS; i++) {
      unsigned long t0 = millis();
      while (!hxReady(ch) && millis() - t0 < 200) {
      }
      sum += hxReadRaw(ch);
    }
    hxOffset[ch] = sum / TARE_READINGS;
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
  for (uint8_t ch = 0; ch < 2; ch++) {
    pinMode(HX_DOUT[ch], INPUT);
    pinMode(HX_SCK[ch], OUTPUT);
    digitalWrite(HX_SCK[ch], LOW);
  }
  uint16_t first = analogRead(PHOTODIODE_PIN);
  for (uint8_t i = 0; i < AVG_N; i++) ring[i] = first;
  ringSum = (uint32_t)first * AVG_N;
  tare();
  char hello[48];
  snprintf(hello, sizeof(hello), "H,fibercal_board,%s,%lu,%u", FW_VERSION, RATE_HZ,
           (unsigned)AVG_N);
  sendLine(hello);
  nextDueUs = micros() + PERIOD_US;
}

void loop() {
  // Load cells convert at 80 Hz; take a conversion whenever one is ready, between samples.
  for (uint8_t ch = 0; ch < 2; ch++) {
    if (hxReady(ch)) {
      forceMilliN[ch] = (long)((hxReadRaw(ch) - hxOffset[ch]) * HX_MN_PER_COUNT[ch]);
    }
  }
  unsigned long now = micros();
  if ((long)(now - nextDueUs) < 0) return;  // wrap-safe: not due yet
  nextDueUs += PERIOD_US;
  if ((long)(now - nextDueUs) > (long)PERIOD_US) nextDueUs = now + PERIOD_US;  // fell behind

  unsigned long t = micros();
  uint16_t raw = analogRead(PHOTODIODE_PIN);
  ringSum = ringSum - ring[ringIndex] + raw;
  ring[ringIndex] = raw;
  ringIndex = (ringIndex + 1) % AVG_N;
  uint16_t adc = (uint16_t)((ringSum + AVG_N / 2) / AVG_N);

  char payload[56];
  snprintf(payload, sizeof(payload), "F,%u,%lu,%u,%ld,%ld", seq, t, adc, forceMilliN[0],
           forceMilliN[1]);
  sendLine(payload);
  seq++;  // uint16: wraps 65535 -> 0, as PROTOCOL.md says
}
