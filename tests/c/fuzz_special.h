/* The special values the fuzz targets substitute for an input a marker byte picks. */
#ifndef FUZZ_SPECIAL_H
#define FUZZ_SPECIAL_H

#include <math.h>
#include <stdint.h>

static inline double special(uint8_t code, double x)  /* inline: unused by the fixed target */
{
    switch (code % 16) {
    case 0: return NAN;
    case 1: return INFINITY;
    case 2: return -INFINITY;
    case 3: return 4.9e-324;
    case 4: return -1e300;
    case 5: return 1e300;
    case 6: return 0.0;
    default: return x;
    }
}

#endif
