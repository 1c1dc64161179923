//! Covariance matrices as MAVLink packs them: PURE.
//!
//! MAVLink has two layouts, each message saying which it uses: the row-major upper-right
//! triangle of a symmetric N×N matrix, N(N+1)/2 values (ODOMETRY's pose and velocity, 6×6 in
//! 21; LOCAL_POSITION_NED_COV, 9×9 in 45), and the whole matrix row-major, N² values
//! (GLOBAL_POSITION_INT_COV, 6×6 in 36). Every one of them means "unknown" by a NaN in the
//! first element.

use nalgebra::SMatrix;

/// The row-major upper-right triangle of the symmetric `m`: row 0's N values, then row 1's
/// N − 1 from the diagonal on, and so on (`L` must be N(N+1)/2; the diagonal of a 6×6 lands at
/// 0, 6, 11, 15, 18, 20). Values that do not fit an f32 saturate to ±f32::MAX, so that a
/// variance never goes out as an infinity.
pub fn upper_triangle<const N: usize, const L: usize>(m: &SMatrix<f64, N, N>) -> [f32; L] {
    debug_assert_eq!(L, N * (N + 1) / 2);
    let mut out = [0.0f32; L];
    let mut k = 0;
    for i in 0..N {
        for j in i..N {
            out[k] = to_f32(m[(i, j)]);
            k += 1;
        }
    }
    out
}

/// The whole of `m`, row-major (`L` must be N²), saturated as [`upper_triangle`].
pub fn row_major<const N: usize, const L: usize>(m: &SMatrix<f64, N, N>) -> [f32; L] {
    debug_assert_eq!(L, N * N);
    let mut out = [0.0f32; L];
    for i in 0..N {
        for j in 0..N {
            out[i * N + j] = to_f32(m[(i, j)]);
        }
    }
    out
}

/// An unknown covariance as MAVLink defines it: NaN in the first element. The rest is zero,
/// as ODOMETRY has always been sent (ArduPilot looks at element 0 only).
pub fn unknown<const L: usize>() -> [f32; L] {
    let mut out = [0.0f32; L];
    out[0] = f32::NAN;
    out
}

/// f64 to f32 with the finite values kept finite; NaN stays NaN.
fn to_f32(v: f64) -> f32 {
    if v.is_nan() {
        f32::NAN
    } else {
        v.clamp(f32::MIN as f64, f32::MAX as f64) as f32
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Matrix3, Matrix6};

    #[test]
    fn a_6x6_packs_its_rows_from_the_diagonal_on() {
        // m[i][j] = 10 i + j for j >= i, symmetric below.
        let m = Matrix6::from_fn(|i, j| (10 * i.min(j) + i.max(j)) as f64);
        let c: [f32; 21] = upper_triangle(&m);
        assert_eq!(
            c,
            [
                0.0, 1.0, 2.0, 3.0, 4.0, 5.0, // row 0
                11.0, 12.0, 13.0, 14.0, 15.0, // row 1
                22.0, 23.0, 24.0, 25.0, // row 2
                33.0, 34.0, 35.0, // row 3
                44.0, 45.0, // row 4
                55.0, // row 5
            ]
        );
        // ArduPilot's posErr and angErr read the diagonal at these indices.
        let diag: Vec<f32> = [0, 6, 11, 15, 18, 20].iter().map(|&i| c[i]).collect();
        assert_eq!(diag, [0.0, 11.0, 22.0, 33.0, 44.0, 55.0]);
    }

    #[test]
    fn row_major_is_the_whole_matrix_and_huge_values_saturate() {
        let m = Matrix3::new(1.0, 2.0, 3.0, 2.0, 1e300, 6.0, 3.0, 6.0, 9.0);
        let c: [f32; 9] = row_major(&m);
        assert_eq!(c, [1.0, 2.0, 3.0, 2.0, f32::MAX, 6.0, 3.0, 6.0, 9.0]);
        let u: [f32; 45] = unknown();
        assert!(u[0].is_nan() && u[1..].iter().all(|v| *v == 0.0));
    }
}
