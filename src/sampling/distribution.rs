//! Piecewise-constant 1D and 2D distributions (pbrt-v4 §A.1, §A.5), used for light selection by
//! power and for importance sampling environment maps.

use glam::Vec2;

/// A piecewise-constant distribution over [0, 1) with `n` equal cells, sampled by inverting its
/// CDF with a binary search. Zero and non-finite weights are treated as zero.
#[derive(Clone, Debug)]
pub struct Distribution1D {
    func: Vec<f32>,
    cdf: Vec<f32>,
    integral: f32,
}

impl Distribution1D {
    /// Builds the distribution from non-negative weights. If every weight is zero the
    /// distribution is uniform (so sampling stays valid), and `integral()` reports 0.
    pub fn new(weights: &[f32]) -> Self {
        let n = weights.len().max(1);
        let func: Vec<f32> = (0..n)
            .map(|i| {
                let w = weights.get(i).copied().unwrap_or(0.0);
                if w.is_finite() && w > 0.0 { w } else { 0.0 }
            })
            .collect();
        let mut cdf = vec![0.0f32; n + 1];
        let mut acc = 0.0f64;
        for i in 0..n {
            acc += func[i] as f64 / n as f64;
            cdf[i + 1] = acc as f32;
        }
        let integral = acc as f32;
        if integral > 0.0 {
            for c in cdf.iter_mut().skip(1) {
                *c /= integral;
            }
        } else {
            for (i, c) in cdf.iter_mut().enumerate() {
                *c = i as f32 / n as f32;
            }
        }
        cdf[n] = 1.0;
        Self {
            func,
            cdf,
            integral,
        }
    }

    pub fn len(&self) -> usize {
        self.func.len()
    }

    pub fn is_empty(&self) -> bool {
        self.func.is_empty()
    }

    /// The integral of the unnormalised function over [0,1).
    pub fn integral(&self) -> f32 {
        self.integral
    }

    /// Samples a cell: returns (index, probability of that cell, remapped u in [0,1) within it).
    #[inline]
    pub fn sample_discrete(&self, u: f32) -> (usize, f32, f32) {
        let n = self.func.len();
        // Largest i with cdf[i] <= u.
        let i = self
            .cdf
            .partition_point(|&c| c <= u)
            .saturating_sub(1)
            .min(n - 1);
        let width = self.cdf[i + 1] - self.cdf[i];
        let remapped = if width > 0.0 {
            ((u - self.cdf[i]) / width).clamp(0.0, 1.0 - f32::EPSILON)
        } else {
            0.5
        };
        (i, width, remapped)
    }

    /// Probability of picking cell `i` with [`Self::sample_discrete`].
    #[inline]
    pub fn pmf(&self, i: usize) -> f32 {
        match (self.cdf.get(i), self.cdf.get(i + 1)) {
            (Some(a), Some(b)) => b - a,
            _ => 0.0,
        }
    }

    /// Samples a continuous x in [0,1): returns (x, density at x, cell index).
    #[inline]
    pub fn sample_continuous(&self, u: f32) -> (f32, f32, usize) {
        let (i, p, du) = self.sample_discrete(u);
        let n = self.func.len() as f32;
        ((i as f32 + du) / n, p * n, i)
    }

    /// Density at x of [`Self::sample_continuous`].
    #[inline]
    pub fn pdf(&self, x: f32) -> f32 {
        let n = self.func.len();
        let i = ((x * n as f32) as usize).min(n - 1);
        self.pmf(i) * n as f32
    }
}

/// A 2D piecewise-constant distribution on [0,1)² as a marginal over rows (v) and conditionals
/// over columns (u) (pbrt-v4 `PiecewiseConstant2D`).
#[derive(Clone, Debug)]
pub struct Distribution2D {
    conditional: Vec<Distribution1D>,
    marginal: Distribution1D,
    width: usize,
}

impl Distribution2D {
    /// `weights` is row-major, `width` × `height`, row 0 at v = 0.
    pub fn new(weights: &[f32], width: usize, height: usize) -> Self {
        let width = width.max(1);
        let height = height.max(1);
        let conditional: Vec<Distribution1D> = (0..height)
            .map(|y| {
                let start = (y * width).min(weights.len());
                let end = ((y + 1) * width).min(weights.len());
                Distribution1D::new(&weights[start..end])
            })
            .collect();
        let row_integrals: Vec<f32> = conditional.iter().map(|c| c.integral()).collect();
        let marginal = Distribution1D::new(&row_integrals);
        Self {
            conditional,
            marginal,
            width,
        }
    }

    /// Integral of the unnormalised function.
    pub fn integral(&self) -> f32 {
        self.marginal.integral()
    }

    /// Samples a point: returns (point, density with respect to area on [0,1)²).
    #[inline]
    pub fn sample(&self, u: Vec2) -> (Vec2, f32) {
        let (v, pdf_v, row) = self.marginal.sample_continuous(u.y);
        let (x, pdf_u, _) = self.conditional[row].sample_continuous(u.x);
        (Vec2::new(x, v), pdf_u * pdf_v)
    }

    /// Density at `p` of [`Self::sample`].
    #[inline]
    pub fn pdf(&self, p: Vec2) -> f32 {
        let h = self.conditional.len();
        let row = ((p.y * h as f32) as usize).min(h - 1);
        self.marginal.pdf(p.y) * self.conditional[row].pdf(p.x)
    }

    pub fn width(&self) -> usize {
        self.width
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sampling::chi2::chi2_test_square;

    #[test]
    fn discrete_frequencies_match_pmf() {
        let w = [1.0, 0.0, 3.0, 6.0, f32::NAN, 0.5];
        let d = Distribution1D::new(&w);
        let mut counts = [0u32; 6];
        let n = 200_000;
        for i in 0..n {
            let u = crate::sampling::SampleStream::new(3, i, 0).next_1d();
            let (k, p, r) = d.sample_discrete(u);
            assert!((0.0..1.0).contains(&r));
            assert!((p - d.pmf(k)).abs() < 1e-6);
            counts[k] += 1;
        }
        assert_eq!(counts[1], 0);
        assert_eq!(counts[4], 0);
        let total: f32 = (0..6).map(|i| d.pmf(i)).sum();
        assert!((total - 1.0).abs() < 1e-5);
        let mut chi = 0.0;
        for k in [0, 2, 3, 5] {
            let e = d.pmf(k) as f64 * n as f64;
            chi += (counts[k] as f64 - e).powi(2) / e;
        }
        // 3 dof, 99.9% quantile 16.27.
        assert!(chi < 16.27, "chi2 {chi}");
    }

    #[test]
    fn all_zero_is_uniform() {
        let d = Distribution1D::new(&[0.0, 0.0, 0.0, 0.0]);
        assert_eq!(d.integral(), 0.0);
        assert!((d.pmf(2) - 0.25).abs() < 1e-6);
    }

    #[test]
    fn chi2_distribution_2d() {
        let (w, h) = (8usize, 6usize);
        let weights: Vec<f32> = (0..w * h)
            .map(|i| ((i * 7919) % 13) as f32 + if i % 5 == 0 { 0.0 } else { 1.0 })
            .collect();
        let d = Distribution2D::new(&weights, w, h);
        let r = chi2_test_square(
            |u| Some(d.sample(u).0),
            |p| d.pdf(p),
            300_000,
            16,
            12,
            4,
            0.01,
            1,
        );
        assert!(r.passed, "{}", r.message);
        // The returned pdf equals pdf() at the sample.
        for i in 0..1000 {
            let u = crate::sampling::SampleStream::new(1, i, 0).next_2d();
            let (p, pdf) = d.sample(u);
            assert!(
                (pdf - d.pdf(p)).abs() <= 1e-3 * pdf.max(1.0),
                "{pdf} vs {}",
                d.pdf(p)
            );
        }
    }
}
