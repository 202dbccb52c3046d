//! Loops compiled for the vector units the CPU has, chosen at run time.
//!
//! The build targets generic x86-64 (SSE2), so that one binary runs on every
//! x86-64 machine. [`wide!`] writes a function's body three times: compiled
//! for AVX-512 (F), for AVX2, and for the baseline; each call takes the widest
//! the CPU has (`is_x86_feature_detected!` caches its answer) unless
//! [`crate::par::Lever::WideGas`] is off. The body is expanded inside each
//! copy, so the closures in it (rayon's row loops) are compiled with that
//! copy's features too: rustc gives a closure its enclosing function's.
//!
//! The three give the same bits: Rust never contracts `a * b + c` into a
//! fused multiply-add, nor reorders a sum, whatever the target features; the
//! wider copies only vectorise more loops (each lane rounded as the scalar
//! operation) and schedule the scalar code with AVX's three-operand forms.

/// Whether [`wide!`] functions take their AVX-512 copy (`avx512`) or their
/// AVX2 copy (`avx2`) on this CPU; both false: the baseline.
#[inline]
pub fn vector_width() -> (bool, bool) {
    #[cfg(target_arch = "x86_64")]
    {
        if crate::par::Lever::WideGas.is_on() {
            let avx512 = std::arch::is_x86_feature_detected!("avx512f");
            return (avx512, !avx512 && std::arch::is_x86_feature_detected!("avx2"));
        }
    }
    (false, false)
}

/// `wide! { fn name(arg: Type, ...) -> Ret { body } }`: the function, its
/// body compiled for AVX-512, for AVX2 and for the baseline (module comment).
/// Plain arguments only (no patterns, no generics).
#[macro_export]
macro_rules! wide {
    ($(#[$attr:meta])* $vis:vis fn $name:ident($($arg:ident : $ty:ty),* $(,)?) $(-> $ret:ty)? $body:block) => {
        $(#[$attr])*
        $vis fn $name($($arg: $ty),*) $(-> $ret)? {
            #[cfg(target_arch = "x86_64")]
            {
                #[target_feature(enable = "avx512f")]
                #[allow(clippy::too_many_arguments)]
                fn avx512($($arg: $ty),*) $(-> $ret)? $body
                #[target_feature(enable = "avx2")]
                #[allow(clippy::too_many_arguments)]
                fn avx2($($arg: $ty),*) $(-> $ret)? $body
                match $crate::wide::vector_width() {
                    // SAFETY: the CPU has the features (asked at run time).
                    (true, _) => return unsafe { avx512($($arg),*) },
                    (_, true) => return unsafe { avx2($($arg),*) },
                    _ => {}
                }
            }
            $body
        }
    };
}
