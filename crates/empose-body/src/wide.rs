//! The hot loops' one concession to the CPU: each is written once, over short
//! fixed-width arrays and a multiply-add `madd`, and compiled twice — for the
//! x86-64 baseline (`a * b + c`) and for AVX2 with FMA (one fused, singly
//! rounded instruction) — picking the second at run time where the CPU has it.
//! Points and affine columns are padded to four lanes so that one AVX2
//! register holds each.

/// A point, direction or matrix column (x, y, z, 0).
pub(crate) type Lanes = [f64; 4];

/// A 3x4 affine map `x -> A x + t` by columns: A's three, then t.
pub(crate) type Affine = [Lanes; 4];

/// Whether this CPU runs the AVX2 + FMA copies.
#[cfg(target_arch = "x86_64")]
pub(crate) fn avx2_fma() -> bool {
    std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma")
}

/// For the tests that compare the two copies: true, with a visible message,
/// where the CPU cannot run the wide one.
#[cfg(all(test, target_arch = "x86_64"))]
pub(crate) fn skip_without_avx2_fma() -> bool {
    let skip = !avx2_fma();
    if skip {
        eprintln!("SKIPPED: this CPU has no AVX2 and FMA, only the baseline path runs");
    }
    skip
}

/// Defines `$name` and its two copies, `$wide` (AVX2 + FMA) and `$base`
/// (baseline); `$name` picks one at run time. The body sees `$madd(a, b, c)` =
/// `a * b + c`, fused in the wide copy.
macro_rules! avx2_where_present {
    ($(#[$doc:meta])* fn $name:ident / $wide:ident / $base:ident ($($arg:ident: $ty:ty),*) $(-> $ret:ty)? |$madd:ident| $body:block) => {
        $(#[$doc])*
        fn $name($($arg: $ty),*) $(-> $ret)? {
            #[cfg(target_arch = "x86_64")]
            if $crate::wide::avx2_fma() {
                // SAFETY: AVX2 and FMA were just detected.
                return unsafe { $wide($($arg),*) };
            }
            $base($($arg),*)
        }

        #[cfg(target_arch = "x86_64")]
        #[target_feature(enable = "avx2,fma")]
        fn $wide($($arg: $ty),*) $(-> $ret)? {
            let $madd = |a: f64, b: f64, c: f64| a.mul_add(b, c);
            $body
        }

        #[inline(always)]
        fn $base($($arg: $ty),*) $(-> $ret)? {
            let $madd = |a: f64, b: f64, c: f64| a * b + c;
            $body
        }
    };
}
pub(crate) use avx2_where_present;

/// `acc + a * s`, lane by lane.
#[inline(always)]
pub(crate) fn axpy(madd: impl Fn(f64, f64, f64) -> f64, a: &Lanes, s: f64, acc: &Lanes) -> Lanes {
    std::array::from_fn(|k| madd(a[k], s, acc[k]))
}

/// `A x + t` for the affine map `m`.
#[inline(always)]
pub(crate) fn apply(madd: impl Fn(f64, f64, f64) -> f64 + Copy, m: &Affine, x: &Lanes) -> Lanes {
    let v = axpy(madd, &m[0], x[0], &m[3]);
    let v = axpy(madd, &m[1], x[1], &v);
    axpy(madd, &m[2], x[2], &v)
}
