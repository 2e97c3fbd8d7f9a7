/* Drives the FS_Sorter function block that iec2c compiled from the generated ST, one scan per
 * request, for tests/test_plc_matiec.py. Build: gcc -I MATIEC/lib/C -I OUTDIR fb_harness.c.
 * stdin, per scan: 1 byte op ('S' scan, 'R' restart the FB instance first), int32 encoder and
 * uint32 clock (big-endian), then the data block (big-endian registers). stdout: the data block
 * after the scan, the valve words (uint32 big-endian each) and 1 byte Tripped. On start it writes
 * the register count and the lane count (uint32 big-endian each). */
#include <stdint.h>
#include <stdio.h>
#include "iec_std_lib.h"

TIME __CURRENT_TIME;
BOOL __DEBUG;

#include "POUS.h"
#include "POUS.c"

static FS_SORTER fb;
#define NREGS (sizeof fb.REGS.value.table / sizeof fb.REGS.value.table[0])
#define LANES (sizeof fb.VALVES.value.table / sizeof fb.VALVES.value.table[0])

static uint32_t get32(const unsigned char *p) {
  return (uint32_t)p[0] << 24 | (uint32_t)p[1] << 16 | (uint32_t)p[2] << 8 | p[3];
}
static void put32(unsigned char *p, uint32_t v) {
  p[0] = v >> 24; p[1] = v >> 16; p[2] = v >> 8; p[3] = v;
}

int main(void) {
  static unsigned char in[9 + 2 * NREGS], out[2 * NREGS + 4 * LANES + 1];
  unsigned char hello[8];
  size_t i;
  put32(hello, NREGS);
  put32(hello + 4, LANES);
  fwrite(hello, 1, sizeof hello, stdout);
  fflush(stdout);
  FS_SORTER_init__(&fb, 0);
  while (fread(in, 1, sizeof in, stdin) == sizeof in) {
    if (in[0] == 'R') FS_SORTER_init__(&fb, 0);
    fb.ENCODER.value = (DINT)get32(in + 1);
    fb.NOWUS.value = get32(in + 5);
    for (i = 0; i < NREGS; i++) fb.REGS.value.table[i] = (WORD)(in[9 + 2 * i] << 8 | in[10 + 2 * i]);
    FS_SORTER_body__(&fb);
    for (i = 0; i < NREGS; i++) {
      out[2 * i] = fb.REGS.value.table[i] >> 8;
      out[2 * i + 1] = fb.REGS.value.table[i] & 0xFF;
    }
    for (i = 0; i < LANES; i++) put32(out + 2 * NREGS + 4 * i, fb.VALVES.value.table[i]);
    out[sizeof out - 1] = fb.TRIPPED.value ? 1 : 0;
    fwrite(out, 1, sizeof out, stdout);
    fflush(stdout);
  }
  return 0;
}
