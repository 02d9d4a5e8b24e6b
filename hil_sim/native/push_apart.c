/*
 * push_apart.c - BENCHMARK.md's push-apart as the plain loop it is defined as.
 *
 * For each episode, one pass over every pair i < j in index order (i major): a pair whose centres
 * are closer than dist_c is moved apart along its centre line, half each, to exactly dist_c;
 * coincident centres are pushed along +x.  Positions are (episodes, n, 2) doubles, updated in place.
 * The arithmetic is the batched torch pass's, operation for operation (hil_sim/physics.py), so the
 * two agree to the bit; build without -ffast-math and with -ffp-contract=off.
 */
#include <math.h>
#include <stdint.h>

void swarmform_push_apart(double *pos, int64_t episodes, int64_t n, double dist_c)
{
    int64_t e, i, j;
    for (e = 0; e < episodes; ++e) {
        double *p = pos + e * n * 2;
        for (i = 0; i < n; ++i) {
            for (j = i + 1; j < n; ++j) {
                double dx = p[2 * j] - p[2 * i];
                double dy = p[2 * j + 1] - p[2 * i + 1];
                double dist = sqrt(dx * dx + dy * dy);
                double ux = 1.0, uy = 0.0, half, sx, sy;
                if (!(dist < dist_c)) {
                    continue;
                }
                if (dist > 0) {
                    ux = dx / dist;
                    uy = dy / dist;
                }
                half = (dist_c - dist) / 2;
                sx = half * ux;
                sy = half * uy;
                p[2 * i] -= sx;
                p[2 * i + 1] -= sy;
                p[2 * j] += sx;
                p[2 * j + 1] += sy;
            }
        }
    }
}
