//! What this CPU (and OS) can run, detected once per process, and the bf16 rounding shared by
//! every bf16 path.

use std::sync::OnceLock;

/// AVX-512 Foundation (the f32 micro-kernel and every AVX-512 epilogue).
pub(crate) fn has_avx512f() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        std::is_x86_feature_detected!("avx512f")
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

/// AVX2 and FMA (the f32 micro-kernel of CPUs without AVX-512).
pub(crate) fn has_avx2_fma() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma")
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

/// AVX512_BF16 (`vdpbf16ps`) beside AVX-512F: the bf16 kernel of CPUs without AMX.
pub(crate) fn has_avx512bf16() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        std::is_x86_feature_detected!("avx512f") && std::is_x86_feature_detected!("avx512bf16")
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

/// AVX512_VNNI (`vpdpbusd`) beside AVX-512F: the int8 kernel.
pub(crate) fn has_avx512vnni() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        std::is_x86_feature_detected!("avx512f") && std::is_x86_feature_detected!("avx512vnni")
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

/// AMX-TILE and AMX-BF16 in CPUID, enabled by the OS in XCR0, and (Linux) the permission to
/// use tile data granted to this process. Asked once; the answer is cached.
pub(crate) fn amx_usable() -> bool {
    static AMX: OnceLock<bool> = OnceLock::new();
    *AMX.get_or_init(|| amx_detect() && has_avx512f() && amx_request_permission())
}

#[cfg(target_arch = "x86_64")]
fn amx_detect() -> bool {
    use core::arch::x86_64::{__cpuid, __cpuid_count};
    // CPUID exists on every x86_64 CPU; leaves are asked only up to the maximum.
    let max_leaf = __cpuid(0).eax;
    if max_leaf < 7 {
        return false;
    }
    let osxsave = __cpuid(1).ecx & (1 << 27) != 0;
    if !osxsave {
        return false;
    }
    let edx = __cpuid_count(7, 0).edx;
    let amx_bf16 = edx & (1 << 22) != 0;
    let amx_tile = edx & (1 << 24) != 0;
    if !(amx_bf16 && amx_tile) {
        return false;
    }
    // SAFETY: OSXSAVE is set, so XGETBV is available.
    let xcr0 = unsafe { xgetbv0() };
    // Bits 17 (XTILECFG) and 18 (XTILEDATA): the OS saves and restores tile state.
    xcr0 & (1 << 17) != 0 && xcr0 & (1 << 18) != 0
}

#[cfg(not(target_arch = "x86_64"))]
fn amx_detect() -> bool {
    false
}

/// # Safety
/// CPUID.1:ECX.OSXSAVE must be set.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "xsave")]
unsafe fn xgetbv0() -> u64 {
    // SAFETY: XGETBV with XCR0 is available (the caller's contract).
    unsafe { core::arch::x86_64::_xgetbv(0) }
}

/// Linux only hands out the (8 KiB) tile data state to processes that ask for it.
#[cfg(all(target_arch = "x86_64", target_os = "linux"))]
fn amx_request_permission() -> bool {
    const ARCH_REQ_XCOMP_PERM: libc::c_long = 0x1023;
    const XFEATURE_XTILEDATA: libc::c_long = 18;
    // SAFETY: arch_prctl with ARCH_REQ_XCOMP_PERM takes two integers and touches no memory of
    // ours; it is process-wide and idempotent.
    let rc = unsafe { libc::syscall(libc::SYS_arch_prctl, ARCH_REQ_XCOMP_PERM, XFEATURE_XTILEDATA) };
    rc == 0
}

/// Other systems enable tile state for every process when XCR0 says so.
#[cfg(all(target_arch = "x86_64", not(target_os = "linux")))]
fn amx_request_permission() -> bool {
    true
}

/// `v` rounded to the nearest bfloat16 (ties to even), as f32. NaN stays NaN.
#[inline]
pub(crate) fn round_bf16(v: f32) -> f32 {
    half::bf16::from_f32(v).to_f32()
}

/// `v` rounded to the nearest bfloat16 (ties to even), as its bits.
#[inline]
pub(crate) fn bf16_bits(v: f32) -> u16 {
    half::bf16::from_f32(v).to_bits()
}
