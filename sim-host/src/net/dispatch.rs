//! Loops compiled twice, for AVX2 with FMA and portably, and chosen at run
//! time: a host built for any x86-64 still runs its hot loops at the
//! width of the machine it is on.
//!
//! Every multiply-add in such a loop is `f32::mul_add` (one rounding in
//! both builds) and the order of every sum is the loop's: the two builds
//! give the same bits.

/// Defines `pub fn $name` over `$body`, dispatching to an AVX2+FMA build
/// of the body when the CPU has both.
macro_rules! dispatched {
    ($(#[$doc:meta])* pub fn $name:ident<const $o:ident: usize>($($arg:ident: $ty:ty),* $(,)?) $(-> $ret:ty)? $body:block) => {
        $(#[$doc])*
        // A kernel takes its operands as flat slices, however many.
        #[allow(clippy::too_many_arguments)]
        pub fn $name<const $o: usize>($($arg: $ty),*) $(-> $ret)? {
            #[inline(always)]
            #[allow(clippy::too_many_arguments)]
            fn body<const $o: usize>($($arg: $ty),*) $(-> $ret)? $body
            #[cfg(target_arch = "x86_64")]
            #[target_feature(enable = "avx2,fma")]
            #[allow(clippy::too_many_arguments)]
            fn fast<const $o: usize>($($arg: $ty),*) $(-> $ret)? {
                body::<$o>($($arg),*)
            }
            #[cfg(target_arch = "x86_64")]
            if std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma") {
                // SAFETY: the CPU has AVX2 and FMA, checked just above.
                return unsafe { fast::<$o>($($arg),*) };
            }
            body::<$o>($($arg),*)
        }
    };
}
