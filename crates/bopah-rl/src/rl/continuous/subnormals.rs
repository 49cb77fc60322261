//! Flush subnormal floats to zero while a network trains (the FTZ and DAZ bits of x86's
//! MXCSR, FZ of aarch64's FPCR; a no-op elsewhere).
//!
//! Why: Adam's first moment of a weight whose gradient is exactly zero (a dead ReLU unit's
//! row, say) decays as `m <- 0.9 m` and, with round-to-nearest, never reaches zero: `0.9 x` of
//! the smallest subnormal rounds back to it. Such weights keep subnormal moments for the rest
//! of the run, and arithmetic on subnormals costs tens of cycles per operation. In the 750-wide
//! VAE of VAE-BC, BCQ and BEAR, the Adam update took most of a long run's step time this way.
//! Flushed, those moments are exactly zero. A subnormal moment moves a normal weight by less
//! than its last bit, so the trained weights are unchanged in practice.
//!
//! The setting belongs to the thread (and threads it spawns meanwhile inherit it):
//! [`flush_subnormals`] sets it and the guard it returns puts the previous setting back when
//! dropped.

/// While alive, this thread flushes subnormal results and inputs to zero.
#[must_use = "the setting lasts only while the guard lives"]
pub struct SubnormalsFlushed {
    #[cfg_attr(not(any(target_arch = "x86_64", target_arch = "aarch64")), allow(dead_code))]
    previous: u64,
}

/// Flush subnormals to zero on this thread until the guard drops.
pub fn flush_subnormals() -> SubnormalsFlushed {
    let previous = imp::read();
    imp::write(previous | imp::FLUSH_BITS);
    SubnormalsFlushed { previous }
}

impl Drop for SubnormalsFlushed {
    fn drop(&mut self) {
        imp::write(self.previous);
    }
}

#[cfg(target_arch = "x86_64")]
mod imp {
    /// MXCSR's flush-to-zero (bit 15) and denormals-are-zero (bit 6).
    pub const FLUSH_BITS: u64 = (1 << 15) | (1 << 6);

    pub fn read() -> u64 {
        let mut csr: u32 = 0;
        // SAFETY: stmxcsr stores the 32-bit control register to the given address.
        unsafe { core::arch::asm!("stmxcsr [{}]", in(reg) &mut csr, options(nostack, preserves_flags)) };
        u64::from(csr)
    }

    pub fn write(value: u64) {
        let csr = value as u32;
        // SAFETY: ldmxcsr loads a control word that read() returned, with only FTZ/DAZ changed.
        unsafe { core::arch::asm!("ldmxcsr [{}]", in(reg) &csr, options(nostack, readonly, preserves_flags)) };
    }
}

#[cfg(target_arch = "aarch64")]
mod imp {
    /// FPCR's flush-to-zero (bit 24).
    pub const FLUSH_BITS: u64 = 1 << 24;

    pub fn read() -> u64 {
        let fpcr: u64;
        // SAFETY: reading FPCR has no side effect.
        unsafe { core::arch::asm!("mrs {}, fpcr", out(reg) fpcr, options(nomem, nostack, preserves_flags)) };
        fpcr
    }

    pub fn write(value: u64) {
        // SAFETY: writes back a control word that read() returned, with only FZ changed.
        unsafe { core::arch::asm!("msr fpcr, {}", in(reg) value, options(nomem, nostack, preserves_flags)) };
    }
}

#[cfg(not(any(target_arch = "x86_64", target_arch = "aarch64")))]
mod imp {
    pub const FLUSH_BITS: u64 = 0;
    pub fn read() -> u64 {
        0
    }
    pub fn write(_: u64) {}
}

#[cfg(all(test, any(target_arch = "x86_64", target_arch = "aarch64")))]
mod tests {
    use super::flush_subnormals;
    use std::hint::black_box;

    /// Adam's moment decay of a weight with zero gradient, `steps` times from `m`.
    fn decayed(mut m: f32, steps: usize) -> f32 {
        for _ in 0..steps {
            m = black_box(0.9f32) * black_box(m) + black_box(0.1f32) * black_box(0.0f32);
        }
        m
    }

    #[test]
    fn a_decaying_moment_sticks_at_a_subnormal_unless_flushed() {
        let unflushed = decayed(1e-3, 2000);
        assert!(
            unflushed > 0.0 && unflushed < f32::MIN_POSITIVE,
            "stuck subnormal: {unflushed:e}"
        );
        {
            let _flushed = flush_subnormals();
            assert_eq!(decayed(1e-3, 2000), 0.0);
            assert_eq!(black_box(f32::MIN_POSITIVE) * black_box(0.5f32), 0.0, "results flushed");
            let sub = black_box(f32::from_bits(1));
            assert_eq!(sub * black_box(1e30f32), 0.0, "subnormal inputs read as zero");
            assert_eq!(
                black_box(1.5f32) * black_box(2.0f32),
                3.0,
                "normal arithmetic unchanged"
            );
        }
        assert_eq!(
            decayed(1e-3, 2000),
            unflushed,
            "the previous setting is back after the guard"
        );
    }

    #[test]
    fn the_setting_is_per_thread() {
        let (go, wait) = std::sync::mpsc::channel::<()>();
        let other = std::thread::spawn(move || {
            wait.recv().unwrap();
            black_box(f32::MIN_POSITIVE) * black_box(0.5f32)
        });
        let _flushed = flush_subnormals();
        go.send(()).unwrap();
        // Compared by its bits: this thread would read the subnormal as zero.
        let theirs = other.join().unwrap().to_bits();
        assert_eq!(
            theirs,
            (f32::MIN_POSITIVE / 2.0).to_bits(),
            "a running thread keeps gradual underflow"
        );
        assert_eq!(black_box(f32::MIN_POSITIVE) * black_box(0.5f32), 0.0);
    }
}
