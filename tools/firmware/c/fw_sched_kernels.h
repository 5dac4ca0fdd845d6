/* fw_sched_kernels.h: the gain schedule's integer kernels (firmware_sim/schedule.py region,
 * fraction, blend), one text for the C app (fw_app.c) and the generated scheduled compensator
 * (finhil.tools.firmware.codegen_schedule inlines it). The includer defines SCHED_QW and
 * SCHED_RECIP_SHIFT (schedule.py QW, RECIP_SHIFT). */

/* the region along one axis, kept while v stays within its box widened by the band h */
static int32_t sched_region(const int32_t *edges, int32_t n, int32_t h, int32_t v, int32_t cur)
{
    int32_t k = 0;
    int lo_ok = cur == 0 || (int64_t)v >= (int64_t)edges[cur - 1] - h;
    int hi_ok = cur == n - 1 || (int64_t)v < (int64_t)edges[cur] + h;
    if (lo_ok && hi_ok) return cur;
    while (k < n - 1 && v >= edges[k]) ++k;
    return k;
}

/* the cell and the position in it, 0..2^QW (the reciprocals: low and high 32-bit words) */
static void sched_fraction(const int32_t *b, const uint32_t *lo, const uint32_t *hi, int32_t n,
                           int32_t v, int32_t *cell, int32_t *f)
{
    int32_t i = 0;
    int64_t d, x;
    if (n == 1) { *cell = 0; *f = 0; return; }
    while (i < n - 2 && v >= b[i + 1]) ++i;
    d = (int64_t)b[i + 1] - b[i];
    x = (int64_t)v - b[i];
    if (x < 0) x = 0;
    if (x > d) x = d;
    *cell = i;
    *f = (int32_t)((x * (int64_t)(((uint64_t)hi[i] << 32) | lo[i])) >> SCHED_RECIP_SHIFT);
}

/* the four corners' weights at fractions fs, fr (they sum to 2^(2 QW)) */
static void sched_weights(int32_t fs, int32_t fr, int64_t w[4])
{
    int64_t gs = ((int64_t)1 << SCHED_QW) - fs, gr = ((int64_t)1 << SCHED_QW) - fr;
    w[0] = gs * gr;
    w[1] = gs * fr;
    w[2] = (int64_t)fs * gr;
    w[3] = (int64_t)fs * fr;
}

/* the bilinear blend of corners c (00, 01, 10, 11) with weights w, rounded half up */
static int32_t sched_blend(int32_t c00, int32_t c01, int32_t c10, int32_t c11, const int64_t *w)
{
    int64_t acc = (int64_t)c00 * w[0] + (int64_t)c01 * w[1] + (int64_t)c10 * w[2]
                + (int64_t)c11 * w[3];
    return (int32_t)((acc + ((int64_t)1 << (2 * SCHED_QW - 1))) >> (2 * SCHED_QW));
}
