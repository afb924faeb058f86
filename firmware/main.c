/* Bare-metal example: the generated controller at 50 Hz from the SysTick timer.
 *
 * Vendor-neutral: only registers of the Cortex-M core itself are touched (SysTick and,
 * with an FPU, CPACR), by address, as plain volatile pointers: no HAL, no vendor or
 * CMSIS headers. The same file builds for ARMv7E-M with an FPU (Cortex-M4F) and for
 * ARMv6-M (Cortex-M0+); see the Makefile. Startup is here too: the vector table, and a
 * reset handler that copies .data, zeroes .bss, enables the FPU and calls main.
 *
 * The sensor and the actuator are stubs (volatile variables): on a board, read_sensors()
 * takes the estimator's position, velocity and yaw and the trajectory generator's
 * reference points over the horizon, and write_actuators() hands roll, pitch and thrust
 * to the attitude loop. All values are empc_real_t: floats for real = "float32" or
 * "float64", for real = "fixed" the integers round(x * 2^q) with q from report.json's
 * "api_q".
 */
#include <stdint.h>

#include "empc.h"
#include "empc_cost.h"

#ifndef CPU_HZ
#define CPU_HZ 16000000u /* core clock (SysTick counts it); the Makefile passes CPU_HZ */
#endif
#define CONTROL_HZ 50u   /* the SysTick rate: the spec's [codegen] rate_hz */
#define STACK_BYTES 2048u  /* what this example leaves for the step (see the linker script) */

/* The controller was generated for this rate, and its step's stack (as measured for this
 * target by empc-gen build --target) fits: compile-time checks, C99 style. */
typedef char controller_built_for_this_rate[((unsigned)EMPC_RATE_HZ == CONTROL_HZ) ? 1 : -1];
#ifdef EMPC_COST_STACK_STEP_BYTES
typedef char step_stack_fits[(EMPC_COST_STACK_STEP_BYTES <= STACK_BYTES) ? 1 : -1];
#endif

/* ---- core registers (ARMv6-M / ARMv7-M system control space) ----------------------- */
#define SYST_CSR (*(volatile uint32_t *)0xE000E010u)  /* SysTick control and status */
#define SYST_RVR (*(volatile uint32_t *)0xE000E014u)  /* SysTick reload value (24 bits) */
#define SYST_CVR (*(volatile uint32_t *)0xE000E018u)  /* SysTick current value */
#define SCB_CPACR (*(volatile uint32_t *)0xE000ED88u) /* coprocessor access (FPU parts) */
#define SYST_CSR_ENABLE 0x1u
#define SYST_CSR_TICKINT 0x2u
#define SYST_CSR_CLKSOURCE 0x4u                       /* count the core clock */

typedef char systick_reload_fits_24_bits[(CPU_HZ / CONTROL_HZ - 1u) <= 0xFFFFFFu ? 1 : -1];

/* ---- startup ----------------------------------------------------------------------- */
extern uint32_t _sidata[], _sdata[], _edata[], _sbss[], _ebss[], _estack[]; /* linker script */

int main(void);
void reset_handler(void);
void default_handler(void);
void systick_handler(void);

typedef union {
    void (*handler)(void);
    uint32_t *stack;
} vector_t;

/* The 16 core exceptions; no peripheral interrupt is used. Unlisted entries are 0. */
__attribute__((section(".isr_vector"), used))
const vector_t vector_table[16] = {
    [0] = { .stack = _estack },          /* initial main stack pointer */
    [1] = { .handler = reset_handler },
    [2] = { .handler = default_handler },  /* NMI */
    [3] = { .handler = default_handler },  /* HardFault */
#if __ARM_ARCH >= 7
    [4] = { .handler = default_handler },  /* MemManage */
    [5] = { .handler = default_handler },  /* BusFault */
    [6] = { .handler = default_handler },  /* UsageFault */
    [12] = { .handler = default_handler }, /* DebugMonitor */
#endif
    [11] = { .handler = default_handler }, /* SVCall */
    [14] = { .handler = default_handler }, /* PendSV */
    [15] = { .handler = systick_handler },
};

void reset_handler(void)
{
    const uint32_t *src = _sidata;
    uint32_t *dst;
    for (dst = _sdata; dst < _edata; ++dst) {
        *dst = *src++;
    }
    for (dst = _sbss; dst < _ebss; ++dst) {
        *dst = 0u;
    }
#if defined(__ARM_FP)
    SCB_CPACR |= 0xFu << 20; /* CP10 and CP11 full access: the FPU, before any float code */
    __asm__ volatile("dsb\n\tisb" ::: "memory");
#endif
    (void)main();
    for (;;) {
    }
}

void default_handler(void)
{
    for (;;) { /* an unexpected exception: stop here for the debugger (or the watchdog) */
    }
}

/* ---- the 50 Hz tick ---------------------------------------------------------------- */
static volatile uint32_t tick_flag; /* set by SysTick, cleared by the control loop */
static volatile uint32_t overruns;  /* ticks that came before the previous one was served */

void systick_handler(void)
{
    if (tick_flag) {
        ++overruns;
    }
    tick_flag = 1u;
}

static void systick_start(void)
{
    SYST_RVR = CPU_HZ / CONTROL_HZ - 1u;
    SYST_CVR = 0u;
    SYST_CSR = SYST_CSR_CLKSOURCE | SYST_CSR_TICKINT | SYST_CSR_ENABLE;
}

/* Sleep until the next tick. Interrupts are masked while the flag is tested, so a tick
 * between the test and WFI is not lost: WFI wakes on a pending interrupt even when it
 * is masked, and the handler runs once CPSIE unmasks it. */
static void wait_for_tick(void)
{
    for (;;) {
        __asm__ volatile("cpsid i" ::: "memory");
        if (tick_flag) {
            tick_flag = 0u;
            __asm__ volatile("cpsie i" ::: "memory");
            return;
        }
        __asm__ volatile("wfi\n\tcpsie i" ::: "memory");
    }
}

/* ---- sensor and actuator stubs ----------------------------------------------------- */
static volatile empc_real_t sensor_position[2];   /* x, y (m), z down frame of empc.h */
static volatile empc_real_t sensor_velocity[2];   /* m/s */
static volatile empc_real_t sensor_yaw;           /* rad */
#ifdef EMPC_REF_DEGREE
/* Floating-point builds form the horizon's reference on board from the path's segments
 * (empc_reference_window): the paper's cubic over 25 s, then its end point, held. */
static const empc_segment_t path[1] = {
    { { {0.0f, 40.0f, 60.0f, 100.0f}, {0.0f, 0.0f, 20.0f, 20.0f} }, 3, 25.0f },
};
#else
/* Fixed-point builds have no reference window: the reference arrives as control points. */
static volatile empc_real_t reference_points[EMPC_N_REF]; /* x row, then y row (m) */
#endif

static volatile empc_real_t actuator_roll;   /* rad */
static volatile empc_real_t actuator_pitch;  /* rad */
static volatile empc_real_t actuator_thrust; /* N */
static volatile int actuator_status;         /* the controller's status code */

static void read_sensors(empc_real_t position[2], empc_real_t velocity[2], empc_real_t *yaw)
{
    int i;
    for (i = 0; i < 2; ++i) {
        position[i] = sensor_position[i];
        velocity[i] = sensor_velocity[i];
    }
    *yaw = sensor_yaw;
}

/* The reference control points over the horizon at tick k (t = k / CONTROL_HZ). */
static int read_reference(uint32_t tick, empc_real_t reference[EMPC_N_REF])
{
#ifdef EMPC_REF_DEGREE
    return empc_reference_window(path, 1, (empc_real_t)tick / (empc_real_t)CONTROL_HZ,
                                 reference);
#else
    int i;
    (void)tick;
    for (i = 0; i < EMPC_N_REF; ++i) {
        reference[i] = reference_points[i];
    }
    return EMPC_OK;
#endif
}

static void write_actuators(const empc_command_t *command, int status)
{
    /* On a negative status the command is already the hover command (empc.h). */
    actuator_roll = command->roll;
    actuator_pitch = command->pitch;
    actuator_thrust = command->thrust;
    actuator_status = status;
}

/* ---- the control loop -------------------------------------------------------------- */
int main(void)
{
    empc_real_t position[2], velocity[2], yaw, reference[EMPC_N_REF];
    empc_command_t command;
    empc_state_t state;  /* the controller's memory between ticks: one per vehicle */
    uint32_t tick = 0u;
    empc_init(&state);
    systick_start();
    for (;;) {
        int status;
        wait_for_tick();
        read_sensors(position, velocity, &yaw);
        if (read_reference(tick++, reference) != EMPC_OK) {
            int i;  /* no reference (a bad path): hold the current position instead */
            for (i = 0; i < EMPC_N_REF; ++i) {
                reference[i] = position[i < EMPC_N_REF / 2 ? 0 : 1];
            }
        }
        status = empc_step(&state, position, velocity, yaw, reference, &command);
        write_actuators(&command, status);
    }
}
