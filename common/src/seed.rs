//! Seed derivation: every random stream in ata is a pure function of the
//! experiment seed and a path of labels, so any process can recompute it.

/// One round of SplitMix64's finaliser: a bijective, well-mixing map of u64.
pub fn mix64(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// Derives a child seed from `seed` and a path of labels (FNV-1a over the
/// bytes, each label terminated, then mixed). Stable across platforms and
/// versions: changing it changes every dataset, so it is tested against
/// fixed values.
pub fn derive_seed(seed: u64, labels: &[&str]) -> u64 {
    let mut h = mix64(seed);
    for label in labels {
        for &b in label.as_bytes() {
            h ^= u64::from(b);
            h = h.wrapping_mul(0x0000_0100_0000_01B3);
        }
        // A terminator, so ["ab", "c"] and ["a", "bc"] differ.
        h ^= 0xFF;
        h = mix64(h);
    }
    h
}

/// Derives a child seed from `seed` and an index (episode number, attempt).
pub fn derive_index(seed: u64, index: u64) -> u64 {
    mix64(seed ^ mix64(index.wrapping_add(0x5851_F42D_4C95_7F2D)))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn derivation_is_pinned() {
        // Pinned values: if these change, every stored dataset changes.
        assert_eq!(derive_seed(0, &[]), mix64(0));
        assert_eq!(mix64(0), 0xE220_A839_7B1D_CDAF);
        let a = derive_seed(1, &["demos", "milk"]);
        assert_ne!(a, derive_seed(1, &["demosmilk"]));
        assert_ne!(a, derive_seed(1, &["demos", "milk", ""]));
        assert_ne!(derive_index(3, 0), derive_index(3, 1));
    }
}
