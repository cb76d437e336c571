// HMDO-TRIG reference firmware (ESP32 Arduino core; any Arduino with a hardware timer works).
// Protocol: docs/trigger-protocol.md. Commands arrive on USB serial and on Bluetooth SPP
// ("HMDO-TRIG"); the trigger edge is on TRIGGER_PIN, 100 us wide, at absolute deadlines.
#include <Arduino.h>
#include "BluetoothSerial.h"

static const int TRIGGER_PIN = 4;
static const uint32_t PULSE_US = 100;
static const char *MODEL = "HMDO-TRIG";
static const char *FIRMWARE = "1.0-esp32";

BluetoothSerial bt;
enum State { IDLE, ARMED, RUNNING };
volatile State state = IDLE;
float rateHz = 30.0f;
uint32_t count = 1;
volatile uint32_t sent = 0;
uint64_t t0 = 0, nextDue = 0, periodUs = 33333;
char serialNo[20];

uint8_t checksum(const char *s) { uint8_t c = 0; while (*s) c ^= (uint8_t)*s++; return c; }

void sendLine(Stream &out, const char *body) {
  char line[128];
  snprintf(line, sizeof line, "%s*%02X\n", body, checksum(body));
  out.print(line);
}

void reply(const char *body) { sendLine(Serial, body); if (bt.hasClient()) sendLine(bt, body); }

void handle(char *line) {
  char *star = strrchr(line, '*');
  if (!star) { reply("ERR UNKNOWN no checksum"); return; }
  *star = 0;
  if (strtoul(star + 1, nullptr, 16) != checksum(line) || strlen(star + 1) != 2) {
    reply("ERR CHECKSUM mismatch"); return;
  }
  char out[100];
  char *verb = strtok(line, " ");
  char *arg = strtok(nullptr, " ");
  if (!verb) { reply("ERR UNKNOWN empty"); return; }
  if (!strcmp(verb, "ID?")) { snprintf(out, sizeof out, "ID %s %s %s", MODEL, FIRMWARE, serialNo); reply(out); }
  else if (!strcmp(verb, "STATUS?")) {
    const char *s = state == IDLE ? "IDLE" : state == ARMED ? "ARMED" : "RUNNING";
    snprintf(out, sizeof out, "STATUS %s %g %lu %lu", s, rateHz, (unsigned long)count, (unsigned long)sent);
    reply(out);
  } else if (!strcmp(verb, "RATE") || !strcmp(verb, "COUNT")) {
    if (state != IDLE) { reply("ERR BUSY not idle"); return; }
    if (!arg) { reply("ERR RANGE missing argument"); return; }
    if (verb[0] == 'R') {
      float r = atof(arg);
      if (r < 1.0f || r > 200.0f) { reply("ERR RANGE rate outside 1..200"); return; }
      rateHz = r; periodUs = (uint64_t)(1e6f / r + 0.5f);
      snprintf(out, sizeof out, "OK RATE %s", arg);
    } else {
      long n = atol(arg);
      if (n < 1 || n > 10000000L) { reply("ERR RANGE count outside 1..10000000"); return; }
      count = n; snprintf(out, sizeof out, "OK COUNT %ld", n);
    }
    reply(out);
  } else if (!strcmp(verb, "ARM")) {
    if (state == RUNNING) { reply("ERR STATE ARM while RUNNING"); return; }
    state = ARMED; sent = 0; reply("OK ARM");
  } else if (!strcmp(verb, "START")) {
    if (state != ARMED) { reply("ERR STATE START while not ARMED"); return; }
    t0 = esp_timer_get_time(); nextDue = t0; state = RUNNING; reply("OK START");
  } else if (!strcmp(verb, "STOP")) {
    state = IDLE; snprintf(out, sizeof out, "OK STOP %lu", (unsigned long)sent); reply(out);
  } else { reply("ERR UNKNOWN verb"); }
}

void poll(Stream &in, char *buf, size_t &len) {
  while (in.available()) {
    char c = in.read();
    if (c == '\r') continue;
    if (c == '\n') { buf[len] = 0; if (len) handle(buf); len = 0; }
    else if (len < 119) buf[len++] = c;
    else len = 0;  // overlong: noise
  }
}

void setup() {
  pinMode(TRIGGER_PIN, OUTPUT);
  digitalWrite(TRIGGER_PIN, LOW);
  Serial.begin(115200);
  uint64_t mac = ESP.getEfuseMac();
  snprintf(serialNo, sizeof serialNo, "ESP%06lX", (unsigned long)(mac & 0xFFFFFF));
  bt.begin(MODEL);
}

void loop() {
  static char ubuf[120], bbuf[120];
  static size_t ulen = 0, blen = 0;
  if (state == RUNNING) {
    uint64_t now = esp_timer_get_time();
    if (now >= nextDue) {
      digitalWrite(TRIGGER_PIN, HIGH);
      delayMicroseconds(PULSE_US);
      digitalWrite(TRIGGER_PIN, LOW);
      char out[48];
      snprintf(out, sizeof out, "PULSE %lu %llu", (unsigned long)sent, (unsigned long long)(now - t0));
      reply(out);
      sent++;
      nextDue = t0 + (uint64_t)sent * periodUs;  // absolute deadlines: no accumulated drift
      if (sent >= count) {
        state = IDLE;
        snprintf(out, sizeof out, "DONE %lu", (unsigned long)sent);
        reply(out);
      }
    }
  }
  poll(Serial, ubuf, ulen);
  poll(bt, bbuf, blen);
}
