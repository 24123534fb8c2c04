//! Windows against plain slicing of the (decimated) stream.

use emg_io::{WindowConfig, Windower};
use proptest::prelude::*;

proptest! {
    #![proptest_config(ProptestConfig { cases: 200, ..ProptestConfig::default() })]

    #[test]
    fn windows_equal_slices(window in 1usize..40, hop in 1usize..50, decimate in 1usize..4, channels in 1usize..5, frames in 0usize..400) {
        let data: Vec<f32> = (0..frames * channels).map(|i| i as f32).collect();
        let mut w = Windower::new(WindowConfig { window, hop, decimate }, channels).unwrap();
        // The oracle: keep every `decimate`-th frame, then take [k*hop, k*hop + window).
        let kept: Vec<usize> = (0..frames).step_by(decimate).collect();
        let mut expected = Vec::new();
        let mut start = 0;
        while start + window <= kept.len() {
            expected.push(kept[start..start + window].to_vec());
            start += hop;
        }
        let mut got = Vec::new();
        for f in 0..frames {
            if let Some(win) = w.push(f as u64 * 10, &data[f * channels..(f + 1) * channels]).unwrap() {
                prop_assert_eq!(win.index as usize, got.len());
                got.push((win.data.to_vec(), win.first_seq, win.last_seq));
            }
        }
        prop_assert_eq!(got.len(), expected.len());
        for ((data_w, first, last), rows) in got.iter().zip(&expected) {
            let want: Vec<f32> = rows.iter().flat_map(|&r| (0..channels).map(move |c| (r * channels + c) as f32)).collect();
            prop_assert_eq!(data_w, &want);
            prop_assert_eq!(*first, rows[0] as u64 * 10);
            prop_assert_eq!(*last, *rows.last().unwrap() as u64 * 10);
        }
    }
}

#[test]
fn reset_starts_over() {
    let mut w = Windower::new(WindowConfig { window: 3, hop: 1, decimate: 1 }, 1).unwrap();
    for i in 0..5 {
        w.push(i, &[i as f32]).unwrap();
    }
    w.reset();
    assert!(w.push(10, &[10.0]).unwrap().is_none());
    assert!(w.push(11, &[11.0]).unwrap().is_none());
    let win = w.push(12, &[12.0]).unwrap().unwrap();
    assert_eq!((win.data, win.first_seq, win.index), (&[10.0, 11.0, 12.0][..], 10, 0));
}
