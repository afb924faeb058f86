/* The narrow product of a fixed-point build (16-bit halves, for cores without a 32 x 32 -> 64
 * multiply): reads lines "c v shift", prints empc_mul(c, v, shift), one per line.
 * Built by tests/test_fixed.py with -DEMPC_WIDE=0 against a build directory named empc. */
#include <stdio.h>

#include "empc.c"

int main(void)
{
    long c, v;
    int shift;
    while (scanf("%ld %ld %d", &c, &v, &shift) == 3) {
        printf("%ld\n", (long)empc_mul((int32_t)c, (int32_t)v, shift));
    }
    return 0;
}
