/*
 * The portable cores this app uses, compiled as one unit: Kbuild builds objects from this folder, and the
 * sources live in ../core and ../../common so that pytest builds the very same files on the host.
 */
#include "../core/cfk_servo.c"
#include "../core/cfk_track.c"
#include "../../common/cfk_msg.c"
