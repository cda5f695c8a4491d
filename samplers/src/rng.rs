//! Reproducible random streams, one per (seed, frame, chain).
//!
//! The triple is hashed with the SplitMix64 finaliser (Steele, Lea & Flood
//! 2014) and the hash seeds a Xoshiro256++ through `seed_from_u64` (which
//! itself expands the seed with SplitMix64). Each chain therefore depends
//! only on its own triple, so output is independent of thread count and of
//! how frames/chains are split across processes. Never `thread_rng`/`StdRng`.

use rand::SeedableRng;
pub use rand_xoshiro::Xoshiro256PlusPlus;

/// SplitMix64 output function (a bijection on `u64`).
pub fn splitmix64(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// The generator of chain `chain_idx` of frame `frame_idx` under `seed`.
pub fn stream(seed: u64, frame_idx: u64, chain_idx: u64) -> Xoshiro256PlusPlus {
    // Chained hashing: h(h(h(seed) ^ frame) ^ chain); distinct odd offsets
    // keep (s, f, c) and permutations of it apart.
    let h0 = splitmix64(seed);
    let h1 = splitmix64(h0 ^ frame_idx.wrapping_mul(0xD1B5_4A32_D192_ED03));
    let h2 = splitmix64(h1 ^ chain_idx.wrapping_mul(0x8CB9_2BA7_2F3D_8DD7));
    Xoshiro256PlusPlus::seed_from_u64(h2)
}

/// A second generator per (seed, frame, chain), independent of [`stream`]:
/// it picks the chain's dispersed start, so the chain's own draws do not
/// depend on how its start was chosen.
pub fn start_stream(seed: u64, frame_idx: u64, chain_idx: u64) -> Xoshiro256PlusPlus {
    let h0 = splitmix64(seed ^ 0x5354_4152_5420_5054); // "START PT"
    let h1 = splitmix64(h0 ^ frame_idx.wrapping_mul(0xD1B5_4A32_D192_ED03));
    let h2 = splitmix64(h1 ^ chain_idx.wrapping_mul(0x8CB9_2BA7_2F3D_8DD7));
    Xoshiro256PlusPlus::seed_from_u64(splitmix64(h2 ^ 0xA076_1D64_78BD_642F))
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::Rng;

    #[test]
    fn streams_reproducible_and_distinct() {
        let first = |s, f, c| stream(s, f, c).next_u64();
        assert_eq!(first(1, 2, 3), first(1, 2, 3));
        let mut seen = std::collections::HashSet::new();
        for s in 0..4 {
            for f in 0..16 {
                for c in 0..16 {
                    assert!(seen.insert(first(s, f, c)), "collision at {s} {f} {c}");
                    assert!(
                        seen.insert(start_stream(s, f, c).next_u64()),
                        "start stream collides at {s} {f} {c}"
                    );
                }
            }
        }
    }
}
