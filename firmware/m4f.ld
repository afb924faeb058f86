/* A generic Cortex-M4F part: 1 MB flash, 128 KB RAM (set ORIGIN and LENGTH for the part). */
MEMORY
{
    FLASH (rx) : ORIGIN = 0x00000000, LENGTH = 1024K
    RAM (rwx) : ORIGIN = 0x20000000, LENGTH = 128K
}

INCLUDE sections.ld
