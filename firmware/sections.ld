/* Sections shared by m4f.ld and m0plus.ld (which give MEMORY): the vector table at the
 * start of flash, code and read-only data (the controller's tables) in flash, .data
 * copied to RAM and .bss zeroed by reset_handler (main.c), the stack at the top of RAM. */
ENTRY(reset_handler)

STACK_SIZE = 2K; /* the link fails if data + bss + this do not fit in RAM */

SECTIONS
{
    .isr_vector :
    {
        KEEP(*(.isr_vector))
    } > FLASH

    .text :
    {
        *(.text .text.*)
        *(.rodata .rodata.*)
        . = ALIGN(4);
    } > FLASH

    .ARM.extab : { *(.ARM.extab* .gnu.linkonce.armextab.*) } > FLASH
    .ARM.exidx : { *(.ARM.exidx* .gnu.linkonce.armexidx.*) } > FLASH

    .data :
    {
        . = ALIGN(4);
        _sdata = .;
        *(.data .data.*)
        . = ALIGN(4);
        _edata = .;
    } > RAM AT > FLASH
    _sidata = LOADADDR(.data);

    .bss (NOLOAD) :
    {
        . = ALIGN(4);
        _sbss = .;
        *(.bss .bss.* COMMON)
        . = ALIGN(4);
        _ebss = .;
    } > RAM

    .stack (NOLOAD) :
    {
        . = ALIGN(8);
        . = . + STACK_SIZE;
    } > RAM

    _estack = ORIGIN(RAM) + LENGTH(RAM);
}
