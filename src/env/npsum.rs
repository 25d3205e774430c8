//! Sums in NumPy's order, so that rewards match Gymnasium to the last bit.
//!
//! `np.sum` over a contiguous array (of any shape: the reduction is over the
//! flat buffer) adds with pairwise summation: blocks of at most 128 values
//! are summed in 8 interleaved partial sums combined as a tree, larger inputs
//! split in two halves (rounded to a multiple of 8) recursively, fewer than 8
//! values are added left to right starting from 0. Floating-point addition
//! is not associative, so a plain left-to-right sum differs in the last bits
//! for more than a few values (Ant's contact cost sums 84).
//!
//! Mirrors `pairwise_sum_@TYPE@` in NumPy's `loops_utils.h.src`; checked
//! against NumPy 2.4 in the unit tests' vectors and by `tests/it/env_parity.rs`.

/// Largest block summed without splitting (NumPy's `PW_BLOCKSIZE`).
const BLOCK: usize = 128;

macro_rules! pairwise {
    ($name:ident, $t:ty) => {
        /// `np.sum` of a contiguous array of this dtype, in NumPy's order.
        pub fn $name(a: &[$t]) -> $t {
            let n = a.len();
            if n < 8 {
                // NumPy starts from 0. (so -0.0 alone sums to +0.0).
                let mut res: $t = 0.0;
                for &x in a {
                    res += x;
                }
                res
            } else if n <= BLOCK {
                let mut r: [$t; 8] = [a[0], a[1], a[2], a[3], a[4], a[5], a[6], a[7]];
                let whole = n - n % 8;
                let mut i = 8;
                while i < whole {
                    for (j, rj) in r.iter_mut().enumerate() {
                        *rj += a[i + j];
                    }
                    i += 8;
                }
                let mut res = ((r[0] + r[1]) + (r[2] + r[3])) + ((r[4] + r[5]) + (r[6] + r[7]));
                for &x in &a[whole..] {
                    res += x;
                }
                res
            } else {
                let mut n2 = n / 2;
                n2 -= n2 % 8;
                $name(&a[..n2]) + $name(&a[n2..])
            }
        }
    };
}

pairwise!(pairwise_sum_f64, f64);
pairwise!(pairwise_sum_f32, f32);

#[cfg(test)]
mod tests {
    use super::*;

    /// The vector `a[i] = ((i * 7919) % 1000) * 1e-3 + 1e-9 * i`, built with
    /// the same IEEE operations as in Python.
    fn vector(n: usize) -> Vec<f64> {
        (0..n)
            .map(|i| ((i * 7919) % 1000) as f64 * 1e-3 + 1e-9 * i as f64)
            .collect()
    }

    /// `np.sum(a)` and `np.sum(a.astype(np.float32))` from NumPy 2.4.6, as bits.
    /// For n = 84 (Ant's cfrc_ext) and 1000 a left-to-right sum differs.
    const NUMPY: [(usize, u64, u32); 5] = [
        (7, 0x4011322d0fbecb12, 0x40899169),
        (16, 0x40208f5c2cfc8d5a, 0x41047ae1),
        (84, 0x4044d12706b6f5c2, 0x42268938),
        (300, 0x4062c4cd2adb75dd, 0x4316266a),
        (1000, 0x407f38020bc382a2, 0x43f9c010),
    ];

    #[test]
    fn matches_numpy_bit_for_bit() {
        for (n, f64_bits, f32_bits) in NUMPY {
            let a = vector(n);
            assert_eq!(pairwise_sum_f64(&a).to_bits(), f64_bits, "f64, n = {n}");
            let b: Vec<f32> = a.iter().map(|&x| x as f32).collect();
            assert_eq!(pairwise_sum_f32(&b).to_bits(), f32_bits, "f32, n = {n}");
        }
        // The order matters for these inputs: a left-to-right sum misses.
        for n in [84, 1000] {
            let a = vector(n);
            assert_ne!(
                a.iter().fold(0.0, |s, x| s + x),
                pairwise_sum_f64(&a),
                "n = {n}"
            );
        }
    }

    #[test]
    fn small_arrays_add_left_to_right_from_zero() {
        assert_eq!(pairwise_sum_f64(&[]), 0.0);
        assert!(pairwise_sum_f64(&[-0.0]).is_sign_positive());
        let a = [0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7];
        assert_eq!(pairwise_sum_f64(&a), a.iter().fold(0.0, |s, x| s + x));
    }

    #[test]
    fn blocks_use_eight_partial_sums() {
        // Left to right, each 1 is lost against 1e16 (its ulp is 2); in the
        // 8 lanes, r0 = 1e16 and r1..r7 = 2 each, combined as a tree:
        // ((1e16 + 2) + 4) + 8.
        let mut a = vec![1.0f64; 16];
        a[0] = 1e16;
        assert_eq!(a.iter().fold(0.0, |s, x| s + x), 1e16);
        assert_eq!(pairwise_sum_f64(&a), 1e16 + 14.0);
    }

    #[test]
    fn float32_stays_float32() {
        // In f32, 2^24 + 1 rounds back to 2^24 at each step.
        assert_eq!(pairwise_sum_f32(&[16777216.0, 1.0, 1.0]), 16777216.0);
    }
}
