//! Floor and round to integers without libm.
//!
//! The baseline x86-64 target has no SSE4.1 `roundsd`, so `f64::floor` and `f64::round`
//! compile to calls into libm, and in the per-cell and per-point loops those calls cost a
//! tenth to a sixth of the run (docs/performance.md). Each function here gives exactly what
//! the std expression in its name gives, from a truncating cast and an exact comparison; the
//! tests compare them bit for bit with std.

/// `v.floor() as i32`, bit for bit (NaN gives 0, values beyond `i32` saturate). The
/// truncation `as i32` rounds towards zero; one is taken off where that rounded up, i.e. for
/// negative non-integers.
#[inline(always)]
pub fn floor_to_i32(v: f64) -> i32 {
    let t = v as i32;
    t.saturating_sub(i32::from((t as f64) > v))
}

/// `x.floor() as i64`: exact below 2⁶², the libm path beyond (and for non-finite values,
/// which convert as the saturating cast does).
#[inline]
pub fn floor_to_i64(x: f64) -> i64 {
    if x.abs() < (1u64 << 62) as f64 {
        let t = x as i64;
        if (t as f64) > x { t - 1 } else { t }
    } else {
        x.floor() as i64
    }
}

/// `x.round() as i64`: the truncation and the fraction `x − trunc(x)` are exact below 2⁵², so
/// ties go away from zero as `round`'s do; the libm path beyond.
#[inline]
pub fn round_to_i64(x: f64) -> i64 {
    if x.abs() < (1u64 << 52) as f64 {
        let t = x as i64;
        let f = x - t as f64;
        t + (f >= 0.5) as i64 - (f <= -0.5) as i64
    } else {
        x.round() as i64
    }
}

/// `v.round() as u8` for v in [0, 255] (grey levels): the integer part plus one where the
/// fraction is at least ½, which is rounding half away from zero; `v − ⌊v⌋` is exact for
/// v ≥ 0 (Sterbenz).
#[inline]
pub fn round_to_u8(v: f32) -> u8 {
    let t = v as u8;
    if v - t as f32 >= 0.5 { t + 1 } else { t }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    /// Values at every edge the functions have: signed zeros, halves, the ends of the exact
    /// ranges and of the integer types, non-finite values, and xorshift values of wide
    /// magnitude and on exact halves.
    pub(crate) fn hard_values() -> Vec<f64> {
        let mut v = vec![
            0.0,
            -0.0,
            0.5,
            -0.5,
            1.0,
            -1.0,
            1.5,
            -2.5,
            -1.0 + f64::EPSILON,
            -1e-300,
            f64::MIN_POSITIVE,
            0.499_999_999_999_999_94,
            -0.499_999_999_999_999_94,
            2147483647.0,
            2147483647.5,
            2147483648.0,
            -2147483648.0,
            -2147483648.5,
            -2147483649.0,
            4_503_599_627_370_495.5,
            4_503_599_627_370_496.0,
            -4_503_599_627_370_497.0,
            4.7e18,
            -4.7e18,
            1e300,
            -1e300,
            f64::INFINITY,
            f64::NEG_INFINITY,
            f64::NAN,
        ];
        // Cell coordinates around every boundary of a 5 cm grid, as `world_to_cell` sees them.
        let mut x = -3.0f64;
        while x < 3.0 {
            v.extend([x, x / 0.05, (x / 0.05).next_up(), (x / 0.05).next_down()]);
            x += 0.0137;
        }
        let mut s = 0x9e37_79b9_7f4a_7c15u64;
        for _ in 0..100_000 {
            s ^= s << 13;
            s ^= s >> 7;
            s ^= s << 17;
            v.push(f64::from_bits(s) % 1e6);
            v.push(((s >> 11) % 70_000) as f64 * 0.5 - 17_000.0);
        }
        v
    }

    #[test]
    fn floors_and_rounds_are_std_bit_for_bit() {
        for v in hard_values() {
            assert_eq!(floor_to_i32(v), v.floor() as i32, "floor_to_i32({v:e})");
            assert_eq!(floor_to_i64(v), v.floor() as i64, "floor_to_i64({v:e})");
            assert_eq!(round_to_i64(v), v.round() as i64, "round_to_i64({v:e})");
        }
    }

    #[test]
    fn grey_rounding_is_std_round() {
        // Every 61st f32 in [0, 255] and the neighbours of each half-way point and integer.
        let mut vs: Vec<f32> = (0..=255f32.to_bits())
            .step_by(61)
            .map(f32::from_bits)
            .collect();
        for k in 0..=255 {
            for c in [k as f32, k as f32 + 0.5] {
                vs.extend([c.next_down(), c, c.next_up()]);
            }
        }
        for v in vs.into_iter().filter(|v| (0.0..=255.0).contains(v)) {
            assert_eq!(round_to_u8(v), v.round() as u8, "{v:e}");
        }
    }
}
