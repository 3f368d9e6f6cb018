/* The least distance between chosen pairs of elements of two chains over a path (controllers/layout.py).
 *
 * The distance of two elements is computed with the arithmetic of layout._segment_distances_xz, operation by
 * operation (built with -ffp-contract=off: every product and sum rounded on its own), so the minimum is the
 * same double as numpy's; most pairs are not computed at most rows (see min_pair_distance).
 */
#include <math.h>
#include <stdint.h>

#define SLACK 1e-12 /* m, per row: far above the rounding of a bound's update, so no pair that may be nearer is left out */

/* Squared distance from p to the segment a + s d, s in [0, 1] (dd = |d|^2): layout._point_segment_sq. */
static double point_segment_sq(double px, double pz, double ax, double az, double dx, double dz, double dd) {
    double wx = px - ax, wz = pz - az;
    double s = (wx * dx + wz * dz) / fmax(dd, 1e-300);
    s = fmin(fmax(s, 0.0), 1.0);
    wx -= s * dx;
    wz -= s * dz;
    return wx * wx + wz * wz;
}

/* layout._segment_distances_xz of one pair. */
static double segment_distance(double a0x, double a0z, double a1x, double a1z, double b0x, double b0z, double b1x,
                               double b1z) {
    double ux = a1x - a0x, uz = a1z - a0z;
    double vx = b1x - b0x, vz = b1z - b0z;
    double wx = b0x - a0x, wz = b0z - a0z;
    double d1 = ux * wz - uz * wx;
    double d2 = ux * (wz + vz) - uz * (wx + vx);
    double d3 = vx * wz - vz * wx;
    double d4 = d3 + (ux * vz - uz * vx);
    if (d1 * d2 < 0 && d3 * d4 < 0) return 0.0;
    double uu = ux * ux + uz * uz, vv = vx * vx + vz * vz;
    a1x = a0x + ux;
    a1z = a0z + uz;
    b1x = b0x + vx;
    b1z = b0z + vz;
    double best = point_segment_sq(a0x, a0z, b0x, b0z, vx, vz, vv);
    best = fmin(best, point_segment_sq(a1x, a1z, b0x, b0z, vx, vz, vv));
    best = fmin(best, point_segment_sq(b0x, b0z, a0x, a0z, ux, uz, uu));
    best = fmin(best, point_segment_sq(b1x, b1z, a0x, a0z, ux, uz, uu));
    return sqrt(best);
}

/* The least distance between the elements i[p] of chain a and k[p] of chain b, p < n_pairs, over the rows
 * t < n_rows. A chain is its joints' x and z, each n_joints x n_rows row-major (joint j of row t at
 * j * n_rows + t). work holds n_pairs + 2 n_joints doubles. INFINITY without pairs or rows.
 *
 * A pair is computed again only when it may be nearer than the least distance so far: between two rows no
 * point of an element moves farther than the farther of its two joints (a point of it is a convex
 * combination of them), so a pair's distance falls by at most the sum of those moves, each bounded by
 * |dx| + |dz|. Each pair keeps that lower bound of its distance from the row it was last computed at; on a
 * path sampled finely it stays above the minimum for many rows. */
double min_pair_distance(const double *ax, const double *az, const double *bx, const double *bz, int64_t n_joints,
                         int64_t n_rows, const int64_t *i, const int64_t *k, int64_t n_pairs, double *work) {
    double best = INFINITY;
    double *bound = work, *move_a = work + n_pairs, *move_b = move_a + n_joints;
    for (int64_t p = 0; p < n_pairs; ++p) bound[p] = -INFINITY;
    for (int64_t t = 0; t < n_rows; ++t) {
        if (t > 0) {
            for (int64_t j = 0; j < n_joints; ++j) {
                int64_t at = j * n_rows + t;
                move_a[j] = fabs(ax[at] - ax[at - 1]) + fabs(az[at] - az[at - 1]);
                move_b[j] = fabs(bx[at] - bx[at - 1]) + fabs(bz[at] - bz[at - 1]);
            }
        }
        for (int64_t p = 0; p < n_pairs; ++p) {
            if (t > 0) {
                double ma = fmax(move_a[i[p]], move_a[i[p] + 1]), mb = fmax(move_b[k[p]], move_b[k[p] + 1]);
                bound[p] -= (ma + mb) * (1.0 + 1e-12) + SLACK;
                if (bound[p] > best) continue;
            }
            int64_t a = i[p] * n_rows + t, b = k[p] * n_rows + t;
            double d = segment_distance(ax[a], az[a], ax[a + n_rows], az[a + n_rows], bx[b], bz[b], bx[b + n_rows],
                                        bz[b + n_rows]);
            bound[p] = d - SLACK;
            best = fmin(best, d);
        }
    }
    return best;
}
