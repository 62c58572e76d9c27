// labkit rover firmware for an Arduino Uno: two DC wheel motors on an L298N-style H-bridge,
// one 1024-pulse encoder per wheel on the interrupt pins 2 and 3.
//
// Protocol (docs/hardware.md): one command per line at 115200 baud, '\n' ended ('\r' ignored);
// every command gets exactly one reply line, "ok [data]" or "err <reason>". Lines starting
// with '#' are logs, never replies.
//
//   ping              -> ok labkit-rover 1
//   forward <cm>      -> drive straight ahead <cm> (0-500)         -> ok (when accepted)
//   backward <cm>     -> drive straight back                       -> ok
//   turnLeft <deg>    -> turn on the spot counter-clockwise (0-360) -> ok
//   turnRight <deg>   -> turn on the spot clockwise                 -> ok
//   stop              -> motors off now                             -> ok
//   odom              -> ok <x_cm> <y_cm> <yaw_deg>  (encoder dead reckoning since power-on)
//
// A move runs in loop() until the encoders reach the target or its time limit passes, so a
// "stop" is obeyed at once. A new move replaces the one in progress.

const long BAUD = 115200;
// H-bridge pins: enable (PWM) and two direction inputs per motor
const int ENA = 5, IN1 = 7, IN2 = 8;    // left motor
const int ENB = 6, IN3 = 9, IN4 = 10;   // right motor
const int ENC_LEFT = 2, ENC_RIGHT = 3;  // encoder channel A (interrupt pins)
const int PWM = 160;                    // drive duty (0-255); the host's speed_m_per_s matches it

const float PULSES_PER_REV = 1024.0;
const float WHEEL_DIAMETER_CM = 6.5;
const float TRACK_WIDTH_CM = 14.0;      // distance between the wheel contact points
const float CM_PER_PULSE = 3.14159265 * WHEEL_DIAMETER_CM / PULSES_PER_REV;
const unsigned long MS_PER_CM_LIMIT = 200;  // time limit of a move: 200 ms per cm (>= 5 cm/s)
const int LINE_MAX = 63;

volatile long pulsesLeft = 0, pulsesRight = 0;
int dirLeft = 0, dirRight = 0;          // +1 forward, -1 backward, 0 stopped
long targetPulses = 0;
long startLeft = 0, startRight = 0;
unsigned long moveDeadline = 0;
bool moving = false;

// odometry (centimetres, radians), updated from the encoder increments
float odomX = 0, odomY = 0, odomYaw = 0;
long lastLeft = 0, lastRight = 0;

char line[LINE_MAX + 1];
int lineLen = 0;
bool lineTooLong = false;

// single-channel encoders count pulses; the direction is the one commanded
void onLeft() { pulsesLeft += (dirLeft >= 0) ? 1 : -1; }
void onRight() { pulsesRight += (dirRight >= 0) ? 1 : -1; }

void setMotor(int en, int inA, int inB, int dir) {
  digitalWrite(inA, dir > 0 ? HIGH : LOW);
  digitalWrite(inB, dir < 0 ? HIGH : LOW);
  analogWrite(en, dir == 0 ? 0 : PWM);
}

void drive(int left, int right) {
  dirLeft = left;
  dirRight = right;
  setMotor(ENA, IN1, IN2, left);
  setMotor(ENB, IN3, IN4, right);
}

void stopMotors() {
  drive(0, 0);
  moving = false;
}

void updateOdometry() {
  noInterrupts();
  long l = pulsesLeft, r = pulsesRight;
  interrupts();
  float dl = (l - lastLeft) * CM_PER_PULSE;
  float dr = (r - lastRight) * CM_PER_PULSE;
  lastLeft = l;
  lastRight = r;
  float d = 0.5 * (dl + dr);
  float dyaw = (dr - dl) / TRACK_WIDTH_CM;
  odomX += d * cos(odomYaw + 0.5 * dyaw);
  odomY += d * sin(odomYaw + 0.5 * dyaw);
  odomYaw += dyaw;
}

void startMove(int left, int right, float wheelCm) {
  noInterrupts();
  startLeft = pulsesLeft;
  startRight = pulsesRight;
  interrupts();
  targetPulses = (long)(wheelCm / CM_PER_PULSE + 0.5);
  moveDeadline = millis() + (unsigned long)(wheelCm * MS_PER_CM_LIMIT) + 500;
  moving = true;
  drive(left, right);
}

void setup() {
  Serial.begin(BAUD);
  pinMode(ENA, OUTPUT); pinMode(IN1, OUTPUT); pinMode(IN2, OUTPUT);
  pinMode(ENB, OUTPUT); pinMode(IN3, OUTPUT); pinMode(IN4, OUTPUT);
  pinMode(ENC_LEFT, INPUT_PULLUP);
  pinMode(ENC_RIGHT, INPUT_PULLUP);
  attachInterrupt(digitalPinToInterrupt(ENC_LEFT), onLeft, RISING);
  attachInterrupt(digitalPinToInterrupt(ENC_RIGHT), onRight, RISING);
  stopMotors();
  Serial.println("# labkit-rover 1 ready");
}

// parse "<number>" into value; false when it is not a number in [0, limit]
bool parseValue(const char *text, float limit, float *value) {
  if (text == NULL || *text == '\0') return false;
  char *end;
  double v = strtod(text, &end);
  if (*end != '\0' || v < 0 || v > limit) return false;
  *value = (float)v;
  return true;
}

void handle(char *cmd) {
  char *arg = strchr(cmd, ' ');
  if (arg != NULL) *arg++ = '\0';
  float v;
  if (strcmp(cmd, "ping") == 0 && arg == NULL) {
    Serial.println("ok labkit-rover 1");
  } else if (strcmp(cmd, "stop") == 0 && arg == NULL) {
    stopMotors();
    Serial.println("ok");
  } else if (strcmp(cmd, "odom") == 0 && arg == NULL) {
    updateOdometry();
    Serial.print("ok ");
    Serial.print(odomX, 1);
    Serial.print(' ');
    Serial.print(odomY, 1);
    Serial.print(' ');
    Serial.println(odomYaw * 180.0 / 3.14159265, 1);
  } else if (strcmp(cmd, "forward") == 0 || strcmp(cmd, "backward") == 0) {
    if (!parseValue(arg, 500, &v)) {
      Serial.println("err bad value (cm 0-500)");
      return;
    }
    int dir = (cmd[0] == 'f') ? 1 : -1;
    startMove(dir, dir, v);
    Serial.println("ok");
  } else if (strcmp(cmd, "turnLeft") == 0 || strcmp(cmd, "turnRight") == 0) {
    if (!parseValue(arg, 360, &v)) {
      Serial.println("err bad value (deg 0-360)");
      return;
    }
    int left = (cmd[4] == 'L') ? -1 : 1;   // turnLeft: left wheel back, right wheel forward
    float arcCm = v / 360.0 * 3.14159265 * TRACK_WIDTH_CM;
    startMove(left, -left, arcCm);
    Serial.println("ok");
  } else {
    Serial.print("err unknown command ");
    Serial.println(cmd);
  }
}

void loop() {
  while (Serial.available() > 0) {
    char c = (char)Serial.read();
    if (c == '\r') continue;
    if (c == '\n') {
      line[lineLen] = '\0';
      if (lineTooLong) {
        Serial.println("err line too long");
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
  if (moving) {
    noInterrupts();
    long doneL = abs(pulsesLeft - startLeft), doneR = abs(pulsesRight - startRight);
    interrupts();
    if ((doneL >= targetPulses && doneR >= targetPulses) || (long)(millis() - moveDeadline) > 0) {
      stopMotors();
    }
  }
  updateOdometry();
}
