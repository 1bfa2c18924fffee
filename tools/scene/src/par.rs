//! Work split over every core and put together in order: the result does not depend on
//! how many cores there are or which finishes first.

/// `f` of each of `0..h` (an image's rows, a batch's candidates), in order, split in
/// contiguous bands, one thread per core.
pub fn map<T: Send>(h: u32, f: impl Fn(u32) -> T + Sync) -> Vec<T> {
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get()) as u32;
    let band = h.div_ceil(cores.clamp(1, h.max(1)));
    if band >= h {
        return (0..h).map(f).collect();
    }
    let f = &f;
    std::thread::scope(|s| {
        let running: Vec<_> = (0..h)
            .step_by(band as usize)
            .map(|first| s.spawn(move || (first..(first + band).min(h)).map(f).collect::<Vec<T>>()))
            .collect();
        running
            .into_iter()
            .flat_map(|r| r.join().expect("a band of rows panicked"))
            .collect()
    })
}

#[cfg(test)]
mod tests {
    #[test]
    fn results_come_back_in_order_for_any_count() {
        for h in [0, 1, 2, 3, 7, 480] {
            assert_eq!(
                super::map(h, |v| v * 2),
                (0..h).map(|v| v * 2).collect::<Vec<_>>()
            );
        }
    }
}
