//! The kernels' bit-identity tests: every instruction set, blocking, split and thread count
//! gives the same bits (each output element one fused multiply-add chain in a fixed order),
//! and the column-free paths give the bits of the column matrix written whole.

use crate::test_util::{randn, R};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

/// The kernels these tests reach into, under the names the tests use.
mod paths {
    pub(crate) use crate::conv::grad::weight_grad;
    pub(crate) use crate::conv::{
        im2col, im2col_into, im2col_par_into, sgemm_cols, ConvCols, Geometry, InferConv,
    };
    pub(crate) use crate::gemm::{
        sgemm, sgemm_on, split_by_columns, PackedRows, Rhs, COL_SPLIT_MIN_COLS, SPLIT_MACS,
    };
    pub(crate) use crate::layout::{to_channels_first, transpose, transpose_cols};
}
use paths as sup;

/// Weights packed ahead give the same bits as packing per product, for row ranges that
/// are whole blocks of the packing and, by falling back, for those that are not, on
/// every instruction set (whose block heights may differ from the packing's).
#[test]
fn prepacked_rows_equal_packing_per_product() {
    let mut rng = ChaCha8Rng::seed_from_u64(33);
    let (m, k, n) = (29, 13, 70);
    let a = randn(&mut rng, m * k, 1.0);
    let b = randn(&mut rng, k * n, 1.0);
    let pre = sup::PackedRows::new(&a, m, k);
    for arch in crate::test_util::instruction_sets() {
        let r = crate::simd::block_rows(arch);
        for (row0, rows) in [(0, m), (0, 2 * r), (r, m - r), (3, 10), (0, 5)] {
            let rhs = sup::Rhs::Matrix { b: &b, ldb: n };
            let a = &a[row0 * k..];
            let mut want = vec![f32::NAN; rows * n];
            let mut got = vec![f32::NAN; rows * n];
            sup::sgemm_on(arch, a, None, rhs, &mut want, rows, k, n, false);
            let p = Some((&pre, row0));
            sup::sgemm_on(arch, a, p, rhs, &mut got, rows, k, n, false);
            assert_eq!(
                got.iter().map(|v| v.to_bits()).collect::<Vec<_>>(),
                want.iter().map(|v| v.to_bits()).collect::<Vec<_>>(),
                "{arch:?}, rows {row0}..{}",
                row0 + rows
            );
        }
    }
}

#[test]
fn transpose_moves_every_element() {
    // Partial tiles both ways, one row or column, and (300 × 250) the parallel bands;
    // with a row stride ld above the columns kept (the weight gradient's padded rows).
    for (rows, cols, ld) in [
        (37, 70, 70),
        (1, 5, 5),
        (64, 32, 32),
        (3, 1, 1),
        (300, 250, 250),
        (300, 250, 256),
        (17, 33, 48),
    ] {
        let src: Vec<f32> = (0..rows * ld).map(|i| i as f32).collect();
        let t = if ld == cols {
            sup::transpose(&src, rows, cols)
        } else {
            sup::transpose_cols(&src, rows, ld, cols)
        };
        assert_eq!(t.len(), rows * cols);
        for r in 0..rows {
            for c in 0..cols {
                assert_eq!(
                    t[c * rows + r],
                    src[r * ld + c],
                    "{rows}×{cols} ld {ld} ({r}, {c})"
                );
            }
        }
    }
}

#[test]
fn sgemm_matches_a_naive_product() -> R {
    let mut rng = ChaCha8Rng::seed_from_u64(21);
    // Shapes with and without 4-row / 16-column tails, and the network's own.
    for &(m, k, n) in &[
        (5, 7, 37),
        (8, 72, 1024),
        (1, 64, 40),
        (64, 576, 16),
        (3, 1, 2),
    ] {
        let a = randn(&mut rng, m * k, 1.0);
        let b = randn(&mut rng, k * n, 1.0);
        let mut out = vec![f32::NAN; m * n];
        sup::sgemm(&a, &b, &mut out, m, k, n);
        for i in 0..m {
            for j in 0..n {
                let want: f64 = (0..k)
                    .map(|q| a[i * k + q] as f64 * b[q * n + j] as f64)
                    .sum();
                let got = out[i * n + j] as f64;
                assert!(
                    (got - want).abs() < 1e-5 * (k as f64).sqrt() * (1.0 + want.abs()),
                    "{m}×{k}×{n} at ({i},{j}): {got} vs {want}"
                );
            }
        }
    }
    Ok(())
}

/// Every instruction set, blocking and split gives the same bits: each element is one
/// fused multiply-add chain over k in order.
#[test]
fn sgemm_gives_the_same_bits_on_every_instruction_set_and_split() -> R {
    let mut rng = ChaCha8Rng::seed_from_u64(23);
    let arches = crate::test_util::instruction_sets();
    // Shapes below and above the split size, with row and column tails, and one row.
    for &(m, k, n) in &[
        (9, 13, 70),
        // One strip of columns: the rows of `a` read in place, not packed.
        (13, 40, 16),
        // Fewer than COL_SPLIT_MIN_COLS columns: halves of rows.
        (64, 576, 256),
        // More: halves of columns, each task all 64 (and 30) rows, written in place.
        (64, 576, 1024 + 24),
        (30, 200, 1100),
        (1, 64, 8192 + 7),
        (20, 300, 400),
        (1, 4096, 600),
        (1, 1 << 19, 5),
        (3, 5, 2),
        // A few rows, split by columns (the narrow layers in training).
        (8, 72, 4096 + 40),
    ] {
        let a = randn(&mut rng, m * k, 1.0);
        let b = randn(&mut rng, k * n, 1.0);
        let rhs = sup::Rhs::Matrix { b: &b, ldb: n };
        let mut want = vec![f32::NAN; m * n];
        // The reference: one thread (no split), scalar.
        rayon::ThreadPoolBuilder::new()
            .num_threads(1)
            .build()?
            .install(|| {
                sup::sgemm_on(pulp::Arch::Scalar, &a, None, rhs, &mut want, m, k, n, false)
            });
        for &arch in &arches {
            for threads in [1, 2] {
                let mut got = vec![f32::NAN; m * n];
                rayon::ThreadPoolBuilder::new()
                    .num_threads(threads)
                    .build()?
                    .install(|| sup::sgemm_on(arch, &a, None, rhs, &mut got, m, k, n, true));
                let same = got
                    .iter()
                    .zip(&want)
                    .all(|(g, w)| g.to_bits() == w.to_bits());
                assert!(same, "{m}×{k}×{n} on {arch:?} with {threads} thread(s)");
            }
        }
    }
    // The shapes above cover both sides of the split size.
    const {
        assert!(9 * 13 * 70 < sup::SPLIT_MACS);
        assert!(64 * 576 * 256 >= sup::SPLIT_MACS);
        assert!(256 < sup::COL_SPLIT_MIN_COLS && 1048 >= sup::COL_SPLIT_MIN_COLS);
        assert!(30 * 200 * 1100 >= sup::SPLIT_MACS);
        assert!(8 * 72 * 4096 >= sup::SPLIT_MACS);
    }
    Ok(())
}

/// Which way a product running as two tasks is split: columns for few rows or many
/// columns, rows otherwise.
#[test]
fn a_split_is_by_columns_for_few_rows_or_many_columns() {
    let b = vec![0f32; 4];
    let rhs = sup::Rhs::Matrix { b: &b, ldb: 2 };
    let by_cols = |m, n| sup::split_by_columns(8, m, n, &rhs);
    assert!(by_cols(8, 100));
    assert!(!by_cols(64, 256));
    assert!(by_cols(64, 1024));
    assert!(by_cols(512, 2048));
}

/// The gemm that reads the column matrix from the input (padded, phase-split; the
/// indirect kernel where output rows are a vector wide, strips copied where not) gives
/// the bits of `sgemm` of `im2col`, on every instruction set and thread count, for both
/// layouts, a window of output rows, and row and column tails.
#[test]
fn column_free_gemm_gives_the_bits_of_gemm_of_im2col() -> R {
    let mut rng = ChaCha8Rng::seed_from_u64(26);
    let arches = crate::test_util::instruction_sets();
    // (B, C, H, W, k, stride, pad, C_out, output rows)
    for (b, c, h, w, k, stride, pad, m, oys) in [
        (1, 3, 13, 13, 3, 1, 1, 5, 0..13),
        (2, 8, 32, 32, 3, 1, 1, 8, 0..32),
        (1, 8, 32, 32, 3, 1, 1, 8, 5..19),
        (3, 4, 9, 11, 3, 2, 1, 20, 0..5),
        (2, 6, 16, 16, 1, 2, 0, 16, 0..8),
        (1, 1, 128, 128, 7, 4, 3, 8, 0..32),
        (1, 3, 40, 36, 7, 2, 3, 9, 3..20),
        (2, 2, 17, 23, 5, 3, 2, 4, 0..6),
        (1, 2, 6, 6, 3, 1, 0, 3, 0..4),
        // Above the split size: halves of columns (8 and 40 rows) and of rows (24 rows,
        // whose halves the indirect kernel reads in place).
        (4, 8, 32, 32, 3, 1, 1, 8, 0..32),
        (2, 16, 32, 32, 3, 1, 1, 40, 0..32),
        (2, 16, 32, 32, 3, 1, 1, 24, 0..32),
    ] {
        for channels_first in [false, true] {
            let g = sup::Geometry {
                b,
                c,
                h,
                w,
                k,
                stride,
                pad,
                channels_first,
            };
            let x = randn(&mut rng, b * c * h * w, 1.0);
            let a = randn(&mut rng, m * g.rows(), 1.0);
            let (kr, n) = (g.rows(), b * oys.len() * g.out_hw().1);
            let mut cols = vec![0f32; kr * n];
            sup::im2col_into(&g, &x, 0..c, oys.clone(), &mut cols);
            let mut want = vec![0f32; m * n];
            sup::sgemm(&a, &cols, &mut want, m, kr, n);
            for &arch in &arches {
                for threads in [1, 2] {
                    let mut got = vec![f32::NAN; m * n];
                    rayon::ThreadPoolBuilder::new()
                        .num_threads(threads)
                        .build()?
                        .install(|| {
                            sup::ConvCols::with(g, &x, oys.clone(), |cc| {
                                sup::sgemm_cols(arch, &a, None, cc, &mut got, m, true)
                            })
                        });
                    assert!(
                        bits_of(&got) == bits_of(&want),
                        "{g:?} rows {oys:?}, {m} out on {arch:?}, {threads} thread(s)"
                    );
                }
            }
        }
    }
    const { assert!(8 * 72 * 4 * 1024 >= sup::SPLIT_MACS) };
    Ok(())
}

/// The product over wide output rows keeps the bits of the column product, for any
/// rows of the output, any block of the weight rows (read from the packed weights at an
/// offset), either layout of a batch, both splits and every vector instruction set.
#[test]
fn wide_product_gives_the_bits_of_the_column_product() -> R {
    let mut rng = ChaCha8Rng::seed_from_u64(31);
    let arches: Vec<_> = crate::test_util::instruction_sets()
        .into_iter()
        .filter(|&a| crate::simd::lanes(a) > 1)
        .collect();
    // (B, C, H, W, k, stride, pad, C_out, output rows, output channels)
    for (b, c, h, w, k, stride, pad, co, oys, chans) in [
        (1, 64, 4, 4, 3, 1, 1, 64, 0..4, 0..64),
        (13, 32, 8, 8, 3, 1, 1, 32, 0..8, 0..32),
        (1, 32, 8, 8, 3, 2, 1, 64, 0..4, 0..64),
        (2, 16, 8, 8, 1, 2, 0, 32, 0..4, 0..32),
        (1, 8, 16, 16, 3, 2, 1, 16, 0..8, 0..16),
        (3, 5, 7, 9, 3, 1, 1, 13, 2..6, 3..13),
        (1, 4, 9, 11, 5, 2, 2, 7, 1..4, 0..7),
        (1, 64, 8, 8, 3, 1, 1, 48, 3..8, 24..48),
        // Large enough to split by weight rows.
        (1, 512, 4, 4, 3, 1, 1, 512, 0..4, 0..512),
    ] {
        for channels_first in [false, true] {
            let g = sup::Geometry {
                b,
                c,
                h,
                w,
                k,
                stride,
                pad,
                channels_first,
            };
            let x = randn(&mut rng, b * c * h * w, 1.0);
            let wv = randn(&mut rng, co * g.rows(), 1.0);
            let conv = sup::InferConv::new(wv.clone(), None, (co, c, k), stride, pad);
            let m = chans.len();
            let n = b * oys.len() * g.out_hw().1;
            let weights = &wv[chans.start * g.rows()..chans.end * g.rows()];
            let mut want = vec![0f32; m * n];
            sup::ConvCols::with(g, &x, oys.clone(), |cc| {
                sup::sgemm_cols(arches[0], weights, None, cc, &mut want, m, false)
            });
            for &arch in &arches {
                for (threads, split) in [(1, false), (2, false), (2, true)] {
                    let mut got = vec![f32::NAN; m * n];
                    rayon::ThreadPoolBuilder::new()
                        .num_threads(threads)
                        .build()?
                        .install(|| {
                            conv.product_wide(
                                arch,
                                g,
                                &x,
                                oys.clone(),
                                chans.clone(),
                                &mut got,
                                split,
                            )
                        });
                    assert!(
                        bits_of(&got) == bits_of(&want),
                        "{g:?} rows {oys:?} channels {chans:?} on {arch:?}, {threads} thread(s)"
                    );
                }
            }
        }
    }
    const { assert!(512 * 4608 * 16 >= sup::SPLIT_MACS) };
    Ok(())
}

/// A strided 1×1 convolution's product through its gathered pixels keeps the bits of
/// the column product through the phase split, for any rows and channels of the
/// output, either layout, stride 2 to 4 and both splits (on the instruction set the
/// process runs on; the column product gives the same bits on each).
#[test]
fn strided_1x1_product_gives_the_bits_of_the_column_product() -> R {
    let mut rng = ChaCha8Rng::seed_from_u64(37);
    // (B, C, H, W, stride, C_out, output rows, output channels)
    for (b, c, h, w, stride, co, oys, chans) in [
        (1, 8, 32, 32, 2, 16, 0..16, 0..16),
        (13, 32, 8, 8, 2, 64, 0..4, 0..64),
        (2, 5, 9, 11, 2, 7, 1..4, 2..7),
        (3, 4, 13, 10, 3, 6, 0..5, 0..6),
        (1, 3, 16, 16, 4, 5, 1..3, 0..5),
        // No output rows, and no images.
        (2, 3, 8, 8, 2, 4, 2..2, 0..4),
        (0, 3, 8, 8, 2, 4, 0..4, 0..4),
        // Large enough to run as two tasks.
        (64, 16, 16, 16, 2, 32, 0..8, 0..32),
    ] {
        for channels_first in [false, true] {
            let g = sup::Geometry {
                b,
                c,
                h,
                w,
                k: 1,
                stride,
                pad: 0,
                channels_first,
            };
            let x = randn(&mut rng, b * c * h * w, 1.0);
            let wv = randn(&mut rng, co * c, 1.0);
            let conv = sup::InferConv::new(wv.clone(), None, (co, c, 1), stride, 0);
            let m = chans.len();
            let n = b * oys.len() * g.out_hw().1;
            let weights = &wv[chans.start * c..chans.end * c];
            let arch = crate::simd::arch();
            let mut want = vec![0f32; m * n];
            sup::ConvCols::with(g, &x, oys.clone(), |cc| {
                sup::sgemm_cols(arch, weights, None, cc, &mut want, m, false)
            });
            for (threads, split) in [(1, false), (2, true)] {
                let mut got = vec![f32::NAN; m * n];
                rayon::ThreadPoolBuilder::new()
                    .num_threads(threads)
                    .build()?
                    .install(|| {
                        conv.product_into(g, &x, oys.clone(), chans.clone(), &mut got, split)
                    });
                assert!(
                    bits_of(&got) == bits_of(&want),
                    "{g:?} rows {oys:?} channels {chans:?} on {arch:?}, {threads} thread(s)"
                );
            }
        }
    }
    const { assert!(64 * 16 * 32 * 8 * 8 >= sup::SPLIT_MACS) };
    Ok(())
}

#[test]
fn weight_gradient_is_one_chain_per_weight_on_every_path() -> R {
    let mut rng = ChaCha8Rng::seed_from_u64(27);
    let arches = crate::test_util::instruction_sets();
    // (B, C, H, W, k, stride, pad, C_out)
    for (b, c, h, w, k, stride, pad, co) in [
        (2, 3, 13, 13, 3, 1, 1, 5),
        (3, 4, 9, 11, 3, 2, 1, 20),
        (2, 6, 16, 16, 1, 2, 0, 16),
        (1, 1, 64, 64, 7, 4, 3, 8),
        (2, 2, 17, 23, 5, 3, 2, 33),
        (1, 2, 6, 6, 3, 1, 0, 3),
        // Enough output channels for the gathered walk (at least 8 vectors: 64 with
        // AVX2, 128 with AVX-512), with a one-vector tail, stride 1 and 2.
        (2, 4, 8, 8, 3, 1, 1, 88),
        (1, 3, 6, 7, 3, 2, 1, 136),
        // Above the split size: two tasks by rows of dwᵀ.
        (4, 8, 32, 32, 3, 1, 1, 8),
    ] {
        for channels_first in [false, true] {
            let g = sup::Geometry {
                b,
                c,
                h,
                w,
                k,
                stride,
                pad,
                channels_first,
            };
            let (rows, n) = (g.rows(), g.cols());
            let x = randn(&mut rng, b * c * h * w, 1.0);
            let dy = randn(&mut rng, co * n, 1.0);
            let mut cols = vec![0f32; rows * n];
            sup::im2col_into(&g, &x, 0..c, 0..g.out_hw().0, &mut cols);
            let mut want = vec![0f32; co * rows];
            for o in 0..co {
                for r in 0..rows {
                    let mut acc = 0f32;
                    for j in 0..n {
                        acc = cols[r * n + j].mul_add(dy[o * n + j], acc);
                    }
                    want[o * rows + r] = acc;
                }
            }
            for &arch in &arches {
                for block in [1, 7, 64, 128, 1024, usize::MAX] {
                    for threads in [1, 2] {
                        let got = rayon::ThreadPoolBuilder::new()
                            .num_threads(threads)
                            .build()?
                            .install(|| sup::weight_grad(arch, g, &x, &dy, co, block, true));
                        assert!(
                            bits_of(&got) == bits_of(&want),
                            "{g:?}, {co} out on {arch:?}, blocks of {block}, {threads} thread(s)"
                        );
                    }
                }
            }
        }
    }
    const { assert!(8 * 72 * 4 * 1024 >= sup::SPLIT_MACS) };
    Ok(())
}

fn bits_of(v: &[f32]) -> Vec<u32> {
    v.iter().map(|f| f.to_bits()).collect()
}

/// The padded phase split of an input (one thread, and split by planes on two) is the
/// definition: phase (py, px) of plane p at (qy, qx) holds x[p, qy·st + py − pad,
/// qx·st + px − pad], zero outside the input; every stride the networks use, odd sizes
/// (partial groups at the row ends), and whatever the buffer held before.
#[test]
fn phase_split_is_the_padded_input_on_any_thread_count() -> R {
    let mut rng = ChaCha8Rng::seed_from_u64(30);
    // 33 × 35 planes are split row by row, the small ones through a gather map.
    let cases = [(1, 1, 3), (2, 1, 3), (2, 0, 1), (3, 2, 5), (4, 3, 7)]
        .into_iter()
        .flat_map(|c| [(c, 33, 35), (c, 4, 5), (c, 7, 6)])
        .chain([((1, 1, 3), 8, 8), ((2, 1, 3), 32, 32), ((2, 1, 3), 31, 33)]);
    for ((st, pad, k), h, w) in cases {
        let (b, c) = (4, 4);
        let g = sup::Geometry {
            b,
            c,
            h,
            w,
            k,
            stride: st,
            pad,
            channels_first: true,
        };
        let x = randn(&mut rng, b * c * h * w, 1.0);
        let (hq, wq) = sup::ConvCols::phase_hw(&g);
        let mut want = vec![0f32; b * c * st * st * hq * wq];
        for (p, out) in want.chunks_exact_mut(st * st * hq * wq).enumerate() {
            for (i, v) in out.iter_mut().enumerate() {
                let (phase, q) = (i / (hq * wq), i % (hq * wq));
                let yp = (q / wq) * st + phase / st;
                let xp = (q % wq) * st + phase % st;
                if (pad..pad + h).contains(&yp) && (pad..pad + w).contains(&xp) {
                    *v = x[p * h * w + (yp - pad) * w + xp - pad];
                }
            }
        }
        for threads in [1, 2] {
            let got = crate::test_util::on_threads(threads, || {
                let mut buf = vec![f32::NAN; want.len()];
                sup::ConvCols::split_into(&g, &x, &mut buf);
                buf
            });
            assert!(
                bits_of(&got) == bits_of(&want),
                "stride {st}, pad {pad}, {h} × {w}, {threads} thread(s)"
            );
        }
    }
    Ok(())
}

#[test]
fn split_im2col_equals_the_serial_one() -> R {
    let mut rng = ChaCha8Rng::seed_from_u64(25);
    for (c, h, k, stride) in [(7, 64, 3, 1), (64, 32, 3, 2), (3, 128, 7, 4)] {
        let g = sup::Geometry {
            b: 1,
            c,
            h,
            w: h,
            k,
            stride,
            pad: k / 2,
            channels_first: false,
        };
        let x = randn(&mut rng, c * h * h, 1.0);
        let mut par = vec![0f32; g.rows() * g.cols()];
        rayon::ThreadPoolBuilder::new()
            .num_threads(2)
            .build()?
            .install(|| sup::im2col_par_into(&g, &x, &mut par));
        assert!(par == sup::im2col(&g, &x), "c {c}, h {h}, k {k}/{stride}");
    }
    Ok(())
}

/// The column matrix of a channels-first input is that of the batch-first one.
#[test]
fn channels_first_im2col_equals_the_batch_first_one() -> R {
    let mut rng = ChaCha8Rng::seed_from_u64(27);
    for (b, c, h, k, stride) in [(3, 4, 9, 3, 1), (2, 5, 12, 3, 2), (4, 1, 16, 7, 4)] {
        let g = sup::Geometry {
            b,
            c,
            h,
            w: h,
            k,
            stride,
            pad: k / 2,
            channels_first: false,
        };
        let x = randn(&mut rng, b * c * h * h, 1.0);
        let x_cf = sup::to_channels_first(&x, b, c, h * h);
        let g_cf = sup::Geometry {
            channels_first: true,
            ..g
        };
        assert!(sup::im2col(&g_cf, &x_cf) == sup::im2col(&g, &x));
    }
    Ok(())
}
