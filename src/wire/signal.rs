//! One CAN signal's layout and scaling (from the DBC) and the raw ↔ physical conversion:
//! Intel bit packing, rounding to nearest (ties to even, as cantools), range checks.

/// One signal's layout and scaling, from the DBC.
#[derive(Debug, Clone, PartialEq)]
pub struct SignalSpec {
    pub name: &'static str,
    /// Intel numbering: bit `start_bit` of the frame is the signal's least significant bit.
    pub start_bit: u8,
    pub len: u8,
    pub signed: bool,
    pub factor: f64,
    pub offset: f64,
    pub min: f64,
    pub max: f64,
    pub unit: String,
    /// `min`/`max` in raw units; decode range checks are done on these integers.
    pub raw_min: i64,
    pub raw_max: i64,
}

/// Why a value does not fit a signal.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ValueFault {
    NonFinite,
    OutOfRange,
}

impl SignalSpec {
    pub(crate) fn mask(&self) -> u64 {
        (1u64 << self.len) - 1
    }

    /// The raw integer in `data` (sign-extended for signed signals).
    pub fn extract(&self, data: &[u8; 8]) -> i64 {
        let bits = (u64::from_le_bytes(*data) >> self.start_bit) & self.mask();
        let sign_bit = 1u64 << (self.len - 1);
        if self.signed && bits & sign_bit != 0 {
            bits as i64 - (1i64 << self.len)
        } else {
            bits as i64
        }
    }

    /// Writes `raw` (two's complement, truncated to `len` bits) into `data`.
    pub fn insert(&self, data: &mut [u8; 8], raw: i64) {
        let mut word = u64::from_le_bytes(*data);
        word &= !(self.mask() << self.start_bit);
        word |= (raw as u64 & self.mask()) << self.start_bit;
        *data = word.to_le_bytes();
    }

    /// Physical → raw: rejects non-finite values and values outside `[min, max]`, rounds to the
    /// nearest raw value (ties to even).
    pub fn raw_from_physical(&self, value: f64) -> Result<i64, ValueFault> {
        if !value.is_finite() {
            return Err(ValueFault::NonFinite);
        }
        if value < self.min || value > self.max {
            return Err(ValueFault::OutOfRange);
        }
        let raw = ((value - self.offset) / self.factor).round_ties_even();
        // min/max lie on the raw grid (checked at build), so the clamp only absorbs float noise.
        Ok((raw as i64).clamp(self.raw_min, self.raw_max))
    }

    /// Raw → physical: rejects raw values outside `[raw_min, raw_max]` (never clamps them).
    pub fn physical_from_raw(&self, raw: i64) -> Result<f64, ValueFault> {
        if raw < self.raw_min || raw > self.raw_max {
            return Err(ValueFault::OutOfRange);
        }
        // raw·factor can land an ulp outside [min, max] (0.001 is not exact in binary); clamping
        // keeps decode → encode closed.
        Ok((raw as f64 * self.factor + self.offset).clamp(self.min, self.max))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn spec(start_bit: u8, len: u8, signed: bool, factor: f64, min: f64, max: f64) -> SignalSpec {
        SignalSpec {
            name: "Test",
            start_bit,
            len,
            signed,
            factor,
            offset: 0.0,
            min,
            max,
            unit: String::new(),
            raw_min: (min / factor).round() as i64,
            raw_max: (max / factor).round() as i64,
        }
    }

    #[test]
    fn encoding_rounds_to_nearest_with_ties_to_even() {
        let speed = spec(0, 16, true, 0.001, -30.0, 30.0);
        // Truncation would give 1 and -1.
        assert_eq!(speed.raw_from_physical(0.0016), Ok(2));
        assert_eq!(speed.raw_from_physical(-0.0016), Ok(-2));
        assert_eq!(speed.raw_from_physical(0.0014), Ok(1));
        assert_eq!(speed.raw_from_physical(30.0), Ok(30_000));
        assert_eq!(speed.raw_from_physical(-30.0), Ok(-30_000));
        let solve = spec(32, 16, false, 20.0, 0.0, 1_310_700.0);
        // 30/20 = 1.5, 50/20 = 2.5, 70/20 = 3.5 (exact in binary): ties go to the even raw value.
        assert_eq!(solve.raw_from_physical(30.0), Ok(2));
        assert_eq!(solve.raw_from_physical(50.0), Ok(2));
        assert_eq!(solve.raw_from_physical(70.0), Ok(4));
        assert_eq!(solve.raw_from_physical(71.0), Ok(4));
    }

    #[test]
    fn physical_range_is_enforced_both_ways() {
        let speed = spec(0, 16, true, 0.001, -30.0, 30.0);
        assert_eq!(
            speed.raw_from_physical(30.0001),
            Err(ValueFault::OutOfRange)
        );
        assert_eq!(
            speed.raw_from_physical(-30.0001),
            Err(ValueFault::OutOfRange)
        );
        assert_eq!(
            speed.raw_from_physical(f64::NAN),
            Err(ValueFault::NonFinite)
        );
        assert_eq!(
            speed.raw_from_physical(f64::NEG_INFINITY),
            Err(ValueFault::NonFinite)
        );
        assert_eq!(speed.physical_from_raw(30_001), Err(ValueFault::OutOfRange));
        assert_eq!(
            speed.physical_from_raw(-32_768),
            Err(ValueFault::OutOfRange)
        );
        assert_eq!(speed.physical_from_raw(30_000), Ok(30.0));
        // 3 · 0.1 is 0.30000000000000004 in f64: decoding stays inside [min, max], so a decoded
        // value always encodes again.
        let sigma = spec(0, 8, false, 0.1, 0.0, 0.3);
        let top = sigma.physical_from_raw(3).expect("in range");
        assert!(3.0 * 0.1 > sigma.max && top == sigma.max);
        assert_eq!(sigma.raw_from_physical(top), Ok(3));
    }

    #[test]
    fn extract_sign_extends_across_byte_boundaries() {
        let north = spec(25, 25, true, 0.01, -160_000.0, 160_000.0);
        let mut data = [0u8; 8];
        north.insert(&mut data, -1);
        // bits 25..50 set: byte 3 bits 1..7, bytes 4 and 5 full, byte 6 bits 0..1.
        assert_eq!(data, [0, 0, 0, 0xFE, 0xFF, 0xFF, 0x03, 0]);
        assert_eq!(north.extract(&data), -1);
        north.insert(&mut data, -16_000_000);
        assert_eq!(north.extract(&data), -16_000_000);
        let ticks = spec(16, 32, false, 1.0, 0.0, 4_294_967_295.0);
        ticks.insert(&mut data, 4_294_967_295);
        assert_eq!(ticks.extract(&data), 4_294_967_295);
        assert_eq!(data[2..6], [0xFF; 4]);
    }

    proptest! {
        #[test]
        fn insert_then_extract_is_identity_and_leaves_neighbours(
            start in 0u8..64, len in 1u8..=32, signed in any::<bool>(),
            noise in any::<[u8; 8]>(), r in any::<i64>()
        ) {
            let len = len.min(64 - start);
            let (lo, hi) = if signed {
                (-(1i64 << (len - 1)), (1i64 << (len - 1)) - 1)
            } else {
                (0, (1i64 << len) - 1)
            };
            let s = spec(start, len, signed, 1.0, lo as f64, hi as f64);
            let raw = lo + r.rem_euclid(hi - lo + 1);
            let mut data = noise;
            s.insert(&mut data, raw);
            prop_assert_eq!(s.extract(&data), raw);
            let mask = ((1u64 << len) - 1) << start;
            let outside = |d: &[u8; 8]| u64::from_le_bytes(*d) & !mask;
            prop_assert_eq!(outside(&data), outside(&noise));
        }
    }
}
