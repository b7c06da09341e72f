//! The fused inference network's tests: the ADF pass, the Monte Carlo head and the ADF
//! linear kernel against their definitions, bit for bit.

use crate::config::*;
use crate::fused::{images_to_tensor, FusedNet};
use crate::net::init_network;
use crate::test_util::{perturb_bn, random_images, tiny_net, R};

#[test]
fn adf_without_noise_equals_deterministic_forward() -> R {
    let cfg = tiny_net();
    let (varmap, net) = init_network(&cfg, 7)?;
    perturb_bn(&varmap, 8)?;
    let adf0 = AdfConfig {
        input_var: 0.0,
        var_floor: 0.0,
    };
    let fused = FusedNet::from_varmap(&cfg, adf0, &varmap)?;
    let imgs = random_images(3, 9);
    let px: Vec<&[u8]> = imgs.iter().map(|v| v.as_slice()).collect();
    let x = images_to_tensor(&px)?;
    let det = fused.forward(&x)?.to_vec2::<f32>()?;
    let eval = net.forward_t(&x, false, None)?.to_vec2::<f32>()?;
    let (am, av) = fused.adf_forward(&x)?;
    for b in 0..3 {
        for j in 0..2 {
            // Folding BN into the conv only reorders float operations.
            assert!(
                (det[b][j] - eval[b][j]).abs() < 1e-4,
                "fused {} vs bn {}",
                det[b][j],
                eval[b][j]
            );
            assert!(
                (am[b][j] - det[b][j] as f64).abs() < 1e-5,
                "adf {} vs det {}",
                am[b][j],
                det[b][j]
            );
            assert!(av[b][j].abs() < 1e-12, "variance {} should be 0", av[b][j]);
        }
    }
    // With input noise the mean moves only slightly and the variance becomes positive.
    let fused_n = FusedNet::from_varmap(&cfg, AdfConfig::default(), &varmap)?;
    let (_, vn) = fused_n.adf_forward(&x)?;
    assert!(vn.iter().all(|v| v[0] > 0.0 && v[1] > 0.0));
    Ok(())
}

/// Every-block sampling runs the stem and the first block once and the samples as a
/// batch from the first mask on: the same bits as running all `n` copies from the input.
#[test]
fn every_block_shares_the_prefix_bit_for_bit() -> R {
    use crate::adf::{self, Gaussian};
    use crate::net::fill_keep_mask;
    use candle_core::Tensor;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;
    let cfg = tiny_net();
    let (varmap, _) = init_network(&cfg, 3)?;
    perturb_bn(&varmap, 4)?;
    let fused = FusedNet::from_varmap(&cfg, AdfConfig::default(), &varmap)?;
    let imgs = random_images(1, 5);
    let x = images_to_tensor(&[imgs[0].as_slice()])?;
    let (n, p) = (5, 0.2);
    let got = fused.adf_hidden(&x, Some((&mut ChaCha8Rng::seed_from_u64(6), n, p)))?;
    // The reference: all n copies from the input, a mask after every block.
    let mut rng = ChaCha8Rng::seed_from_u64(6);
    let floor = fused.adf_cfg.var_floor;
    let mut g = fused.adf_stem(&x.repeat((n, 1, 1, 1))?)?;
    for b in &fused.blocks {
        let y = adf::relu(&b.c1.adf(&g)?, floor)?;
        let y = b.c2.adf(&y)?;
        let s = match &b.down {
            Some(d) => d.adf(&g)?,
            None => g.clone(),
        };
        g = adf::relu(&adf::add(&y, &s)?, floor)?;
        let mut m = vec![0f32; g.mean.elem_count()];
        fill_keep_mask(&mut rng, p, &mut m);
        let mask = Tensor::from_vec(m, g.mean.shape(), g.mean.device())?;
        g = adf::dropout(&g, &mask)?;
    }
    let want = adf::relu(&fused.fc1.adf(&adf::global_avg_pool(&g)?)?, floor)?;
    let bits = |g: &Gaussian| -> std::result::Result<Vec<u32>, candle_core::Error> {
        let m = g.mean.flatten_all()?.to_vec1::<f32>()?;
        let v = g.var.flatten_all()?.to_vec1::<f32>()?;
        Ok(m.iter().chain(&v).map(|f| f.to_bits()).collect())
    };
    assert_eq!(got.mean.dims(), &[n, cfg.hidden]);
    assert!(bits(&got)? == bits(&want)?, "every-block samples differ");
    Ok(())
}

/// The framework placement's samples, run channels first, give the bits of the same
/// steps on `[n, C, H, W]` tensors (the channel masks drawn in the same order).
#[test]
fn framework_planes_equal_the_tensor_steps_bit_for_bit() -> R {
    use crate::adf::{self, Gaussian};
    use crate::net::fill_keep_mask;
    use crate::test_util::bits;
    use candle_core::Tensor;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;
    let cfg = tiny_net();
    let (varmap, _) = init_network(&cfg, 8)?;
    perturb_bn(&varmap, 9)?;
    let fused = FusedNet::from_varmap(&cfg, AdfConfig::default(), &varmap)?;
    let imgs = random_images(1, 10);
    let x = images_to_tensor(&[imgs[0].as_slice()])?;
    let (n, p) = (3, 0.3);
    let got = fused.adf_hidden_framework(&x, n, &mut ChaCha8Rng::seed_from_u64(11), p)?;
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    let floor = fused.adf_cfg.var_floor;
    type R2<T> = std::result::Result<T, Box<dyn std::error::Error>>;
    let mut drop = |g: &Gaussian| -> R2<Gaussian> {
        let (b, c, _, _) = g.mean.dims4()?;
        let mut m = vec![0f32; b * c];
        fill_keep_mask(&mut rng, p, &mut m);
        let mask = Tensor::from_vec(m, (b, c, 1, 1), g.mean.device())?;
        Ok(Gaussian {
            mean: g.mean.broadcast_mul(&mask)?,
            var: g.var.broadcast_mul(&mask.sqr()?)?,
        })
    };
    let mut g = drop(&fused.adf_stem(&x.repeat((n, 1, 1, 1))?)?)?;
    for b in &fused.blocks {
        let y = drop(&adf::relu(&b.c1.adf(&g)?, floor)?)?;
        let s = match &b.down {
            Some(d) => d.adf(&g)?,
            None => g.clone(),
        };
        g = drop(&adf::relu(&adf::add(&b.c2.adf(&y)?, &s)?, floor)?)?;
    }
    let want = adf::relu(&fused.fc1.adf(&adf::global_avg_pool(&g)?)?, floor)?;
    assert_eq!(got.mean.dims(), &[n, cfg.hidden]);
    assert_eq!(bits(&got.mean)?, bits(&want.mean)?);
    assert_eq!(bits(&got.var)?, bits(&want.var)?);
    Ok(())
}

/// One image's ADF pass (channels first, mean and variance on a task each) gives the
/// bits of the same image in a batch (split by image), on one thread and two, with a
/// trunk whose last maps are narrower than a vector (the wide product).
#[test]
fn one_image_adf_equals_its_batch_row_bit_for_bit() -> R {
    use crate::test_util::bits;
    let cfg = NetConfig {
        width: 8,
        stem_stride: 2,
        ..tiny_net()
    };
    let (varmap, _) = init_network(&cfg, 12)?;
    perturb_bn(&varmap, 13)?;
    let adf = AdfConfig {
        input_var: 0.01,
        ..AdfConfig::default()
    };
    let fused = FusedNet::from_varmap(&cfg, adf, &varmap)?;
    let imgs = random_images(3, 14);
    let px: Vec<&[u8]> = imgs.iter().map(|i| i.as_slice()).collect();
    for threads in [1, 2] {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()?;
        pool.install(|| -> crate::error::Result<()> {
            let batch = fused.adf_hidden(&images_to_tensor(&px)?, None)?;
            for (i, p) in px.iter().enumerate() {
                let one = fused.adf_hidden(&images_to_tensor(&[p])?, None)?;
                assert_eq!(bits(&one.mean)?, bits(&batch.mean.narrow(0, i, 1)?)?);
                assert_eq!(bits(&one.var)?, bits(&batch.var.narrow(0, i, 1)?)?);
            }
            Ok(())
        })?;
    }
    Ok(())
}

/// The variance weights squared as they are read are `flush_subnormal(w·w)` exactly,
/// at the edge too: one input of variance 1 makes each output variance its weight's
/// square.
#[test]
fn squares_made_as_read_are_the_flushed_squares() {
    let edge = kernels::adf_linear::SQUARE_SUBNORMAL_BELOW;
    let (below, above) = (
        f32::from_bits(edge.to_bits() - 1),
        f32::from_bits(edge.to_bits() + 1),
    );
    let mut wt = vec![
        edge, -edge, below, -below, above, 1e-30, 1e-19, 0.0, -0.0, 0.5, -3.0,
    ];
    wt.resize(kernels::adf_linear::STRIP + 5, 0.25);
    let n_out = wt.len();
    let lin = super::AdfLinear::new(super::FLinear {
        wt: wt.clone(),
        b: vec![0.0; n_out],
        n_in: 1,
        n_out,
    });
    for arch in crate::test_util::instruction_sets() {
        let (mut om, mut ov) = (vec![0f32; n_out], vec![0f32; n_out]);
        let (xm, xv) = ([0f32], [1f32]);
        kernels::adf_linear::linear_rows_on(
            arch,
            &xm,
            Some(&xv),
            &lin.packed,
            Some(&[]),
            1,
            &mut om,
            Some(&mut ov),
        );
        for (w, v) in wt.iter().zip(&ov) {
            let want = crate::adf::flush_subnormal(w * w);
            assert_eq!(v.to_bits(), want.to_bits(), "w = {w:e}, {arch:?}");
        }
    }
}

/// Head-only MC of one image in one pass (`fc1`, ReLU and the head's products split by
/// hidden units) gives the bits of the general path (the hidden Gaussian, then
/// [`FusedNet::mc_head`]), with and without the log-variance head, on one thread and
/// two.
#[test]
fn one_image_head_mc_equals_the_general_path_bit_for_bit() -> R {
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;
    for log_var in [false, true] {
        // 200 hidden units: the split falls inside (multiples of the 32-unit strips).
        let cfg = NetConfig {
            width: 4,
            stem_pool: false,
            hidden: 200,
            log_var,
            ..tiny_net()
        };
        let (varmap, _) = init_network(&cfg, 21)?;
        perturb_bn(&varmap, 22)?;
        let fused = FusedNet::from_varmap(&cfg, AdfConfig::default(), &varmap)?;
        let imgs = random_images(2, 23);
        for threads in [1, 2] {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()?;
            pool.install(|| -> crate::error::Result<()> {
                for img in &imgs {
                    let x = images_to_tensor(&[img.as_slice()])?;
                    let g = fused.adf_hidden(&x, None)?;
                    let hm = g.mean.flatten_all()?.to_vec1::<f32>()?;
                    let hv = g.var.flatten_all()?.to_vec1::<f32>()?;
                    let (p, n) = (0.3, 7);
                    let want = fused.mc_head(&hm, &hv, &mut ChaCha8Rng::seed_from_u64(4), p, n);
                    let mut rng = ChaCha8Rng::seed_from_u64(4);
                    let got = fused.mc_head_image(&x, &mut rng, p, n)?;
                    assert_eq!(format!("{got:?}"), format!("{want:?}"), "log_var {log_var}");
                }
                Ok(())
            })?;
        }
    }
    Ok(())
}

/// The one-pass ADF convolution + residual + ReLU gives the bits of the three steps one
/// after the other, for one image (split by rows) and a batch (split by image), on one
/// thread and two, with a strided convolution and without a residual.
#[test]
fn adf_relu_equals_conv_add_relu_bit_for_bit() -> R {
    use crate::adf::{self, Gaussian};
    use crate::test_util::{bits, randn};
    use candle_core::{Device, Tensor};
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;
    let cfg = tiny_net();
    let (varmap, _) = init_network(&cfg, 11)?;
    perturb_bn(&varmap, 12)?;
    let fused = FusedNet::from_varmap(&cfg, AdfConfig::default(), &varmap)?;
    type Res<T> = std::result::Result<T, Box<dyn std::error::Error>>;
    let mut rng = ChaCha8Rng::seed_from_u64(13);
    let mut gauss = |shape: (usize, usize, usize, usize)| -> Res<Gaussian> {
        let n = shape.0 * shape.1 * shape.2 * shape.3;
        let v: Vec<f32> = randn(&mut rng, n, 0.3).iter().map(|z| z * z).collect();
        Ok(Gaussian {
            mean: Tensor::from_vec(randn(&mut rng, n, 1.0), shape, &Device::Cpu)?,
            var: Tensor::from_vec(v, shape, &Device::Cpu)?,
        })
    };
    let floor = 1e-6;
    // Block 2 of stage 2: conv1 has stride 2; its conv2 takes a residual.
    let blk = &fused.blocks[2];
    let (c, w) = (blk.c1.mean.c_in, blk.c1.mean.c_out);
    for b in [1, 3] {
        let x = gauss((b, c, 9, 11))?;
        let (ho, wo) = blk.c1.mean.out_hw(9, 11);
        let y = gauss((b, w, ho, wo))?;
        let s = gauss((b, w, ho, wo))?;
        let want1 = adf::relu(&blk.c1.adf(&x)?, floor)?;
        let want2 = adf::relu(&adf::add(&blk.c2.adf(&y)?, &s)?, floor)?;
        for threads in [1, 2] {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()?;
            let (got1, got2) = pool.install(|| -> crate::error::Result<(Gaussian, Gaussian)> {
                Ok((
                    blk.c1.adf_relu(&x, None, floor)?,
                    blk.c2.adf_relu(&y, Some(&s), floor)?,
                ))
            })?;
            for (got, want) in [(&got1, &want1), (&got2, &want2)] {
                assert_eq!(got.mean.dims(), want.mean.dims());
                assert_eq!(
                    bits(&got.mean)?,
                    bits(&want.mean)?,
                    "mean, b {b}, {threads} t"
                );
                assert_eq!(bits(&got.var)?, bits(&want.var)?, "var, b {b}, {threads} t");
            }
        }
    }
    // A residual of the wrong shape is an error, not a panic.
    let x = gauss((1, w, 4, 4))?;
    assert!(blk
        .c2
        .adf_relu(&x, Some(&gauss((1, w, 3, 4))?), floor)
        .is_err());
    Ok(())
}

/// The ADF linear layer gives the same bits for a batch as row by row (blocks of four
/// rows, split between tasks), and matches an f64 reference.
#[test]
fn adf_linear_batch_equals_rows_bit_for_bit() -> R {
    use crate::adf::Gaussian;
    use crate::test_util::randn;
    use candle_core::{Device, Tensor};
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;
    let mut rng = ChaCha8Rng::seed_from_u64(8);
    let (n_in, n_out, b) = (24, 16 * 5 + 3, 13);
    let mut wt = randn(&mut rng, n_in * n_out, 0.5);
    // Weights whose squares are subnormal (flushed in the variance weights), and the
    // edge of that: 2⁻⁶³ (square 2⁻¹²⁶, the least normal) and the floats beside it.
    for w in wt.iter_mut().step_by(37) {
        *w *= 1e-20;
    }
    let edge = kernels::adf_linear::SQUARE_SUBNORMAL_BELOW;
    let below = f32::from_bits(edge.to_bits() - 1);
    let above = f32::from_bits(edge.to_bits() + 1);
    for (i, w) in [edge, -edge, below, -below, above, 0.0, -0.0]
        .into_iter()
        .enumerate()
    {
        wt[5 + 41 * i] = w;
    }
    assert!(!(edge * edge).is_subnormal() && (below * below).is_subnormal());
    let lin = super::AdfLinear::new(super::FLinear {
        wt: wt.clone(),
        b: randn(&mut rng, n_out, 0.1),
        n_in,
        n_out,
    });
    let xm = randn(&mut rng, b * n_in, 1.0);
    let xv: Vec<f32> = randn(&mut rng, b * n_in, 0.3)
        .iter()
        .map(|v| v * v)
        .collect();
    let g =
        |m: &[f32], v: &[f32], rows: usize| -> std::result::Result<Gaussian, candle_core::Error> {
            Ok(Gaussian {
                mean: Tensor::from_vec(m.to_vec(), (rows, n_in), &Device::Cpu)?,
                var: Tensor::from_vec(v.to_vec(), (rows, n_in), &Device::Cpu)?,
            })
        };
    let all = lin.adf(&g(&xm, &xv, b)?)?;
    // Every instruction set gives the same bits.
    let arches = crate::test_util::instruction_sets();
    // `squared`: the squares made from the weights as they are read (no packed squares).
    let on = |arch, squared: bool| {
        let (mut om, mut ov) = (vec![0f32; b * n_out], vec![0f32; b * n_out]);
        let (p, p2) = (
            &lin.packed,
            if squared { &[][..] } else { &lin.packed2[..] },
        );
        let (xv, ov_) = (Some(&xv[..]), Some(&mut ov[..]));
        kernels::adf_linear::linear_rows_on(arch, &xm, xv, p, Some(p2), n_in, &mut om, ov_);
        (om, ov)
    };
    let (sm, sv) = on(pulp::Arch::Scalar, false);
    let same = |a: &[f32], b: &[f32]| a.iter().zip(b).all(|(x, y)| x.to_bits() == y.to_bits());
    for &arch in &arches {
        for squared in [false, true] {
            let (om, ov) = on(arch, squared);
            assert!(
                same(&om, &sm) && same(&ov, &sv),
                "{arch:?}, squared {squared}"
            );
        }
        // The mean alone: the same chains.
        let mut m = vec![0f32; b * n_out];
        kernels::adf_linear::linear_rows_on(arch, &xm, None, &lin.packed, None, n_in, &mut m, None);
        assert!(same(&m, &sm), "mean alone, {arch:?}");
    }
    // The deterministic forward over the packed strips equals the one over `wt`, for a
    // batch (split by rows) and one row (split by strips).
    for rows in [b, 1] {
        let x = Tensor::from_vec(xm[..rows * n_in].to_vec(), (rows, n_in), &Device::Cpu)?;
        let packed = lin.fwd(&x)?.flatten_all()?.to_vec1::<f32>()?;
        let plain = lin.lin.fwd(&x)?.flatten_all()?.to_vec1::<f32>()?;
        assert!(same(&packed, &plain), "forward, {rows} row(s)");
    }
    let (am, av) = (all.mean.to_vec2::<f32>()?, all.var.to_vec2::<f32>()?);
    for r in 0..b {
        let x = r * n_in..(r + 1) * n_in;
        let one = lin.adf(&g(&xm[x.clone()], &xv[x], 1)?)?;
        let (om, ov) = (one.mean.to_vec2::<f32>()?, one.var.to_vec2::<f32>()?);
        for j in 0..n_out {
            assert_eq!(am[r][j].to_bits(), om[0][j].to_bits(), "mean ({r}, {j})");
            assert_eq!(
                av[r][j].to_bits(),
                ov[0][j].to_bits(),
                "variance ({r}, {j})"
            );
            let (mut wm, mut wv) = (lin.lin.b[j] as f64, 0f64);
            for k in 0..n_in {
                let w = wt[k * n_out + j] as f64;
                wm += xm[r * n_in + k] as f64 * w;
                wv += xv[r * n_in + k] as f64 * w * w;
            }
            assert!((am[r][j] as f64 - wm).abs() < 1e-4 * (1.0 + wm.abs()));
            assert!((av[r][j] as f64 - wv).abs() < 1e-4 * (1.0 + wv));
        }
    }
    Ok(())
}
