/*
 * sense.c - what every robot measures of every other, noise-free (hil_sim/sensing.py's sense()).
 *
 * For episode e and robots i != j: j is a neighbour when |p_j - p_i|^2 < r_comm^2; then
 *   rel_pos[e,i,j]     = R(-theta_i) (p_j - p_i)     (x forward, y left)
 *   rel_heading[e,i,j] = wrap(theta_j - theta_i)     into (-pi, pi]
 *   range[e,i,j]       = |rel_pos|
 * and all three are exactly zero otherwise.  cos and sin of the headings come in precomputed (the
 * torch form's own values), and every other operation is the torch form's, in its order, so the
 * two agree to the bit (tests/test_physics.py); build with -ffp-contract=off.
 */
#include <math.h>
#include <stdint.h>

static const double PI = 3.141592653589793;
static const double TWO_PI = 6.283185307179586;

/* torch.remainder for doubles: fmod, moved into the divisor's sign */
static double remainder_like_torch(double a, double b)
{
    double m = fmod(a, b);
    if (m != 0 && ((b < 0) != (m < 0))) {
        m += b;
    }
    return m;
}

/* hil_sim.physics.wrap */
static double wrap(double a)
{
    double out = PI - remainder_like_torch(PI - a, TWO_PI);
    return out <= -PI ? out + TWO_PI : out;
}

void swarmform_sense(const double *pos, const double *heading, const double *cos_h, const double *sin_h,
                     int64_t episodes, int64_t n, double r_comm, uint8_t *mask, double *rel_pos,
                     double *rel_heading, double *range)
{
    int64_t e, i, j;
    const double r2 = r_comm * r_comm;
    for (e = 0; e < episodes; ++e) {
        const double *p = pos + e * n * 2;
        const double *h = heading + e * n;
        for (i = 0; i < n; ++i) {
            const double c = cos_h[e * n + i], s = sin_h[e * n + i];
            const int64_t row = (e * n + i) * n;
            for (j = 0; j < n; ++j) {
                const double dx = p[2 * j] - p[2 * i];
                const double dy = p[2 * j + 1] - p[2 * i + 1];
                const int64_t k = row + j;
                if (j == i || !(dx * dx + dy * dy < r2)) {
                    mask[k] = 0;
                    rel_pos[2 * k] = rel_pos[2 * k + 1] = 0.0;
                    rel_heading[k] = range[k] = 0.0;
                    continue;
                }
                {
                    const double bx = c * dx + s * dy;
                    const double by = -s * dx + c * dy;
                    mask[k] = 1;
                    rel_pos[2 * k] = bx;
                    rel_pos[2 * k + 1] = by;
                    rel_heading[k] = wrap(h[j] - h[i]);
                    range[k] = sqrt(bx * bx + by * by);
                }
            }
        }
    }
}
