/* A generic Cortex-M0+ part: 256 KB flash, 32 KB RAM (set ORIGIN and LENGTH for the part). */
MEMORY
{
    FLASH (rx) : ORIGIN = 0x00000000, LENGTH = 256K
    RAM (rwx) : ORIGIN = 0x20000000, LENGTH = 32K
}

INCLUDE sections.ld
