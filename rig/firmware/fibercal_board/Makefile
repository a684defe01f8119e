# Builds fibercal_board.ino with arduino-mk against Debian's arduino-core-avr (Arduino Uno).
# Called by the top-level `make firmware`, which sets OBJDIR to the gitignored build directory.
BOARD_TAG = uno
TARGET = fibercal_board
ARDUINO_DIR ?= /usr/share/arduino
ARDMK_DIR ?= /usr/share/arduino
AVR_TOOLS_DIR ?= /usr
OBJDIR ?= ../../../build/firmware
# Debian pairs arduino-core-avr 1.8.7 with gcc-avr 5.4, whose <float.h> defines DECIMAL_DIG
# for C only (gcc >= 6 also for C++11): the core's WString.cpp needs it.
CXXFLAGS += -DDECIMAL_DIG=__DECIMAL_DIG__
include $(ARDMK_DIR)/Arduino.mk
