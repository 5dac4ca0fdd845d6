/* main_m4.c: the C firmware on a Cortex-M4 (ARM MPS2 AN386, as qemu-system-arm emulates it):
 * its CAN is SLCAN on UART0 (a CMSDK APB UART, polled), its step cost is read from SysTick
 * (the 25 MHz system clock, a 24-bit down-counter) and reported in FW_PERF; FW_STATUS's
 * StepTimeUs stays 0, as in lockstep for every firmware (SYNC is the only clock).
 * The image is the .fw_image flash section, checked by its CRC at boot; its commands come only
 * from the bus (the command computer's OP_CMD and OP_PARAM). */
#include "fw_app.h"
#include "fw_slcan.h"

#define UART0_DATA (*(volatile uint32_t *)0x40004000u)
#define UART0_STATE (*(volatile uint32_t *)0x40004004u)
#define UART0_CTRL (*(volatile uint32_t *)0x40004008u)
#define UART0_BAUDDIV (*(volatile uint32_t *)0x40004010u)
#define UART0_INTCLEAR (*(volatile uint32_t *)0x4000400Cu)
#define NVIC_ISER0 (*(volatile uint32_t *)0xE000E100u)
#define NVIC_ICPR0 (*(volatile uint32_t *)0xE000E280u)
#define UART0_RX_IRQ 0u /* the MPS2's UART0 receive interrupt */
#define SYST_CSR (*(volatile uint32_t *)0xE000E010u)
#define SYST_RVR (*(volatile uint32_t *)0xE000E014u)
#define SYST_CVR (*(volatile uint32_t *)0xE000E018u)

extern uint32_t _sidata, _sdata, _edata, _sbss, _ebss, _estack;
int main(void);

/* The C library is not linked: what the compiler may call for struct copies and loops. */
void *memcpy(void *d, const void *s, unsigned int n);
void *memset(void *d, int c, unsigned int n);
void *memcpy(void *d, const void *s, unsigned int n)
{
    uint8_t *dp = d;
    const uint8_t *sp = s;
    while (n--) *dp++ = *sp++;
    return d;
}
void *memset(void *d, int c, unsigned int n)
{
    uint8_t *dp = d;
    while (n--) *dp++ = (uint8_t)c;
    return d;
}

void reset_handler(void);
void reset_handler(void)
{
    uint32_t *s = &_sidata, *d = &_sdata;
    while (d < &_edata) *d++ = *s++;
    for (d = &_sbss; d < &_ebss; ++d) *d = 0;
    (void)main();
    for (;;) {
    }
}

static void hang(void)
{
    for (;;) {
    }
}

typedef union {
    void (*fn)(void);
    const void *sp;
} vector_t;

/* The vector table: the initial stack pointer, then the handlers (Thumb addresses). */
__attribute__((section(".vectors"), used)) static const vector_t vectors[16] = {
    {.sp = &_estack}, {.fn = reset_handler}, {.fn = hang}, {.fn = hang}, {.fn = hang},
    {.fn = hang}, {.fn = hang}, {.sp = 0}, {.sp = 0}, {.sp = 0}, {.sp = 0}, {.fn = hang},
    {.fn = hang}, {.sp = 0}, {.fn = hang}, {.fn = hang}};

static fw_node_t node;
static fw_slcan_t sl;

static void uart_put(char c)
{
    while (UART0_STATE & 1u) {
    }
    UART0_DATA = (uint8_t)c;
}

static void send_frame(void *ctx, const fw_frame_t *f)
{
    char line[24];
    uint32_t n, i;
    (void)ctx;
    if (!sl.open) return;
    n = fw_slcan_format(f, line);
    for (i = 0; i < n; ++i) uart_put(line[i]);
}

static uint32_t systick_up(void) { return 0xFFFFFFu - (SYST_CVR & 0xFFFFFFu); }

int main(void)
{
    UART0_BAUDDIV = 16u;
    UART0_CTRL = 3u | 8u; /* TX and RX enabled, the receive interrupt (it only wakes WFI) */
    __asm__ volatile("cpsid i"); /* no handler runs: a pending interrupt just ends WFI */
    NVIC_ISER0 = 1u << UART0_RX_IRQ;
    SYST_RVR = 0xFFFFFFu;
    SYST_CVR = 0u;
    SYST_CSR = 5u; /* enabled, processor clock, no interrupt */
    fw_node_init(&node, &fw_image, send_frame, 0);
    node.cycles = systick_up;
    for (;;) {
        fw_frame_t f;
        int got;
        while (!(UART0_STATE & 2u)) {
            /* idle until a byte comes: the emulator serves the line at once instead of
             * between long runs of a busy loop (no step is ever timed across it) */
            __asm__ volatile("wfi");
            UART0_INTCLEAR = 2u;
            NVIC_ICPR0 = 1u << UART0_RX_IRQ;
        }
        got = fw_slcan_feed(&sl, (uint8_t)UART0_DATA, &f);
        if (got == 1) fw_node_handle(&node, &f);
        else if (got == 2) { uart_put('\r'); fw_node_boot_up(&node); }
        else if (got == 3) uart_put('\r');
    }
}
