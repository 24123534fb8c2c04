//! The loops the register-tiled kernels share: the row-count dispatch ([`by_rows`]), the block
//! pairs and row tiles of the block kernels ([`block_pairs_by_row_tiles`]) and their entry
//! ([`block_kernel`]).

#![cfg(target_arch = "x86_64")]

/// `match` on a micro-tile's row count: `by_rows!(mr, R => f::<R>(t); 1 2 3)` calls the
/// kernel monomorphised for that many rows (`R` a const in each arm).
macro_rules! by_rows {
    ($mr:expr, $r:ident => $call:expr; $($n:literal)*) => {
        match $mr {
            $($n => {
                const $r: usize = $n;
                $call
            })*
            other => unreachable!("micro-tile of {other} rows"),
        }
    };
}
pub(crate) use by_rows;

/// The outer loop of the register-tiled kernels (`vdpbf16ps`, `vpdpbusd`): 16-filter blocks
/// `[b0, b1)` two at a time (the last one alone when the count is odd), and for each, the `m`
/// output rows in micro-tiles of at most `mr_max` rows shared out evenly (50 rows are
/// 13 + 13 + 12 + 12, not 14 + 14 + 14 + 8): `f(first_row, rows, block, two_blocks)`.
pub(crate) fn block_pairs_by_row_tiles(m: usize, mr_max: usize, b0: usize, b1: usize, mut f: impl FnMut(usize, usize, usize, bool)) {
    let tiles = m.div_ceil(mr_max);
    let mut blk = b0;
    while blk < b1 {
        let two = blk + 1 < b1;
        let mut row = 0;
        for t in 0..tiles {
            let mr = m / tiles + usize::from(t < m % tiles);
            f(row, mr, blk, two);
            row += mr;
        }
        blk += if two { 2 } else { 1 };
    }
}

/// The mask of the first `valid` of 16 lanes (all 16 from 16 on).
#[inline(always)]
pub(crate) fn lanes(valid: usize) -> u16 {
    if valid >= 16 {
        0xFFFF
    } else {
        ((1u32 << valid) - 1) as u16
    }
}

/// Prefetches `lines` cache lines from `first` into L2, spread evenly (Bresenham) over `steps`
/// calls of [`L2Spread::step`]: the panel kernels fetch their next K block while they compute
/// this one.
pub(crate) struct L2Spread {
    next: *const i8,
    lines: usize,
    steps: usize,
    acc: usize,
}

impl L2Spread {
    #[inline(always)]
    pub(crate) fn new(first: *const u8, lines: usize, steps: usize) -> L2Spread {
        L2Spread { next: first as *const i8, lines, steps, acc: 0 }
    }

    /// One step's share of the prefetches (a prefetch never faults: only an address).
    #[inline(always)]
    pub(crate) fn step(&mut self) {
        use core::arch::x86_64::{_mm_prefetch, _MM_HINT_T1};
        self.acc += self.lines;
        while self.acc >= self.steps {
            // SAFETY: SSE is in every x86_64 CPU; a prefetch only names an address.
            unsafe { _mm_prefetch::<_MM_HINT_T1>(self.next) };
            self.next = self.next.wrapping_add(64);
            self.acc -= self.steps;
        }
    }
}

/// The entry of a block kernel (`vdpbf16ps`, `vpdpbusd`), written once: `conv` computes 16-filter
/// blocks `[b0, b1)` of one window two at a time, over micro-tiles of at most `MR_MAX` rows,
/// each a call of the kernel file's `micro::<rows, two_blocks>(&Tile)`. The file names its
/// target features, its packed weights and the row counts `micro` is built for, and gives
/// `conv`'s safety contract as doc lines.
macro_rules! block_kernel {
    ($(#[$doc:meta])* features = $features:literal, weights = $weights:ty, rows = $($rows:literal)*) => {
        $(#[$doc])*
        #[target_feature(enable = $features)]
        pub(crate) unsafe fn conv(a: &ConvArgs, w: &$weights, b0: usize, b1: usize) {
            crate::kernels::tiles::block_pairs_by_row_tiles(a.m, MR_MAX, b0, b1, |row, mr, blk, two| {
                let tile = Tile { a, w, row, blk };
                // SAFETY: forwarded from the caller; `blk + 1` is a block of `w` when `two`.
                unsafe {
                    if two {
                        dispatch::<true>(mr, &tile)
                    } else {
                        dispatch::<false>(mr, &tile)
                    }
                }
            });
        }

        struct Tile<'a> {
            a: &'a ConvArgs,
            w: &'a $weights,
            /// First output row of the micro-tile.
            row: usize,
            /// First 16-filter block.
            blk: usize,
        }

        #[target_feature(enable = $features)]
        unsafe fn dispatch<const TWO: bool>(mr: usize, t: &Tile) {
            // SAFETY: forwarded from `conv`.
            unsafe { crate::kernels::tiles::by_rows!(mr, R => micro::<R, TWO>(t); $($rows)*) }
        }
    };
}
pub(crate) use block_kernel;
