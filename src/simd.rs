//! Which vector instructions the particle filter's hot loops use. Every level computes
//! the same bits (each kernel does the portable code's operations in the same order, with
//! no fused multiply-adds), so the level changes the speed, never a result; benchmarks
//! and tests run a lower one beside the best to show both.

/// A kernel level, from none to the widest.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum Level {
    /// Plain Rust, one value at a time (what the compiler makes of it).
    Portable,
    /// 256-bit vectors with gathers.
    Avx2,
    /// 512-bit vectors, masks, scatters and 64-bit products (AVX-512 F, VL and DQ).
    Avx512,
}

impl Level {
    /// The best level this CPU runs.
    pub fn detected() -> Level {
        #[cfg(target_arch = "x86_64")]
        {
            use std::arch::is_x86_feature_detected as has;
            if has!("avx512f") && has!("avx512vl") && has!("avx512dq") {
                return Level::Avx512;
            }
            if has!("avx2") {
                return Level::Avx2;
            }
        }
        Level::Portable
    }

    /// Every level this CPU runs, lowest first.
    pub fn available() -> Vec<Level> {
        [Level::Portable, Level::Avx2, Level::Avx512]
            .into_iter()
            .filter(|&l| l <= Level::detected())
            .collect()
    }

    pub fn name(self) -> &'static str {
        match self {
            Level::Portable => "portable",
            Level::Avx2 => "AVX2",
            Level::Avx512 => "AVX-512",
        }
    }
}
