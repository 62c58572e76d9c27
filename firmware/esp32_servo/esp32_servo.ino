// labkit pan-servo firmware for an ESP32 (Arduino core + the ESP32Servo library).
//
// Protocol (docs/hardware.md): one command per line at 115200 baud, '\n' ended ('\r' ignored);
// every command gets exactly one reply line, "ok [data]" or "err <reason>". Lines starting
// with '#' are logs, never replies.
//
//   ping            -> ok labkit-servo 1
//   <pin> <angle>   -> positional servo on <pin> to <angle> (integer 0-180)   -> ok
//   forward         -> continuous-rotation servo turns one way                 -> ok
//   backward        -> ... the other way                                       -> ok
//   stop            -> neutral pulse (continuous servo stops)                  -> ok
//
// The host times a turn (forward ... stop). If no stop comes within MAX_RUN_MS the servo
// stops on its own, so a crashed host cannot leave the head spinning.

#include <ESP32Servo.h>

const int SERVO_PIN = 13;             // the signal wire of the pan servo
const long BAUD = 115200;
const int NEUTRAL_US = 1500;          // continuous servo: stopped
const int SPEED_US = 200;             // pulse offset for forward/backward (tune the speed)
const unsigned long MAX_RUN_MS = 10000;
const int LINE_MAX = 63;

Servo servo;
char line[LINE_MAX + 1];
int lineLen = 0;
bool lineTooLong = false;
bool moving = false;
unsigned long movingSince = 0;

void setup() {
  Serial.begin(BAUD);
  servo.setPeriodHertz(50);
  servo.attach(SERVO_PIN, 500, 2500);
  servo.writeMicroseconds(NEUTRAL_US);
  Serial.println("# labkit-servo 1 ready");
}

void reply(const char *text) { Serial.println(text); }

void stopServo() {
  servo.writeMicroseconds(NEUTRAL_US);
  moving = false;
}

// true when s is a non-empty string of decimal digits
bool isNumber(const char *s) {
  if (*s == '\0') return false;
  for (; *s; s++) {
    if (*s < '0' || *s > '9') return false;
  }
  return true;
}

void handle(char *cmd) {
  if (strcmp(cmd, "ping") == 0) {
    reply("ok labkit-servo 1");
  } else if (strcmp(cmd, "stop") == 0) {
    stopServo();
    reply("ok");
  } else if (strcmp(cmd, "forward") == 0 || strcmp(cmd, "backward") == 0) {
    int sign = (cmd[0] == 'f') ? 1 : -1;
    servo.writeMicroseconds(NEUTRAL_US + sign * SPEED_US);
    moving = true;
    movingSince = millis();
    reply("ok");
  } else {
    // "<pin> <angle>"
    char *space = strchr(cmd, ' ');
    if (space == NULL) {
      Serial.print("err unknown command ");
      Serial.println(cmd);
      return;
    }
    *space = '\0';
    const char *pinText = cmd;
    const char *angleText = space + 1;
    if (!isNumber(pinText)) {
      Serial.print("err unknown command ");
      Serial.println(pinText);
    } else if (atoi(pinText) != SERVO_PIN) {
      Serial.print("err unknown pin ");
      Serial.println(pinText);
    } else if (!isNumber(angleText) || atoi(angleText) > 180) {
      Serial.print("err bad angle ");
      Serial.println(angleText);
    } else {
      moving = false;
      servo.write(atoi(angleText));
      reply("ok");
    }
  }
}

void loop() {
  while (Serial.available() > 0) {
    char c = (char)Serial.read();
    if (c == '\r') continue;
    if (c == '\n') {
      line[lineLen] = '\0';
      if (lineTooLong) {
        reply("err line too long");
      } else if (lineLen > 0) {
        handle(line);
      }
      lineLen = 0;
      lineTooLong = false;
    } else if (lineLen < LINE_MAX) {
      line[lineLen++] = c;
    } else {
      lineTooLong = true;
    }
  }
  if (moving && millis() - movingSince > MAX_RUN_MS) {
    stopServo();
    Serial.println("# watchdog: no stop within MAX_RUN_MS, stopped");
  }
}
