//! Instruction embeddings without any download.
//!
//! The paper's policy reads a BERT embedding of the instruction. Here the
//! default is feature hashing: every lower-cased word and every pair of
//! adjacent words is hashed (FNV-1a) to a bucket and a sign, and the vector
//! is L2-normalised. It is deterministic, needs no model file, and tells the
//! ten LIBERO-Object instructions apart (they differ in the object's words,
//! which land in different buckets). A real sentence encoder can replace it
//! behind [`InstructionEncoder`].

/// Turns an instruction into a fixed-size vector.
pub trait InstructionEncoder {
    fn dim(&self) -> usize;
    fn encode(&self, instruction: &str) -> Vec<f32>;
}

/// Hashed bag of words and word pairs.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct HashedWords {
    pub dim: usize,
}

fn fnv1a(bytes: &[u8]) -> u64 {
    let mut h: u64 = 0xCBF2_9CE4_8422_2325;
    for &b in bytes {
        h ^= u64::from(b);
        h = h.wrapping_mul(0x0000_0100_0000_01B3);
    }
    h
}

impl InstructionEncoder for HashedWords {
    fn dim(&self) -> usize {
        self.dim
    }

    fn encode(&self, instruction: &str) -> Vec<f32> {
        let words: Vec<String> = instruction
            .split(|c: char| !c.is_alphanumeric())
            .filter(|w| !w.is_empty())
            .map(str::to_lowercase)
            .collect();
        let mut v = vec![0.0f32; self.dim];
        let mut add = |feature: &str| {
            let h = fnv1a(feature.as_bytes());
            let bucket = (h % self.dim as u64) as usize;
            // The top bit picks the sign, so collisions tend to cancel
            // rather than pile up.
            v[bucket] += if h >> 63 == 0 { 1.0 } else { -1.0 };
        };
        for w in &words {
            add(w);
        }
        for pair in words.windows(2) {
            add(&format!("{} {}", pair[0], pair[1]));
        }
        let norm = v.iter().map(|x| x * x).sum::<f32>().sqrt();
        if norm > 0.0 {
            v.iter_mut().for_each(|x| *x /= norm);
        }
        v
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::Task;

    #[test]
    fn deterministic_normalised_and_distinct_per_task() {
        let enc = HashedWords { dim: 64 };
        let all: Vec<Vec<f32>> = Task::all().map(|t| enc.encode(&t.instruction())).collect();
        for (i, a) in all.iter().enumerate() {
            assert_eq!(a.len(), 64);
            assert!((a.iter().map(|x| x * x).sum::<f32>() - 1.0).abs() < 1e-5);
            for b in &all[i + 1..] {
                let cos: f32 = a.iter().zip(b).map(|(x, y)| x * y).sum();
                assert!(cos < 0.95, "two instructions embed almost alike: {cos}");
            }
        }
        assert_eq!(
            enc.encode("Pick up the milk"),
            enc.encode("pick up  the MILK")
        );
    }
}
