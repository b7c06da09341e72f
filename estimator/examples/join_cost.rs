//! Cost of one `rayon::join` of two tiny tasks on a 2-thread pool, with `gap_us` of serial
//! work between joins: `join_cost [gap_us]`.
fn spin(us: f64) -> f64 {
    let t = std::time::Instant::now();
    let mut x = 0.0f64;
    while t.elapsed().as_secs_f64() * 1e6 < us {
        x += 1.0;
    }
    x
}
fn main() {
    let gap: f64 = std::env::args()
        .nth(1)
        .and_then(|s| s.parse().ok())
        .unwrap_or(10.0);
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(2)
        .build()
        .unwrap();
    pool.install(|| {
        let n = 20000;
        let t = std::time::Instant::now();
        for _ in 0..n {
            spin(gap);
            rayon::join(|| spin(5.0), || spin(5.0));
        }
        let per = t.elapsed().as_secs_f64() * 1e6 / n as f64 - gap - 5.0;
        println!("gap {gap} us: join overhead {per:.2} us (0 = perfect overlap of two 5 us tasks)");
    });
}
