//! Calibration stations: one known truth vector plus what the sensor read there (raw
//! samples, or their mean with an optional sample covariance and count).

use alloc::string::String;

use crate::linalg::{Mat3, Vec3};

/// Fewest samples from which a station's 3×3 sample covariance is estimated (with fewer the
/// estimate is singular, so the station is treated as "mean only").
pub const MIN_SAMPLES_FOR_COVARIANCE: usize = 4;

/// One station, summarised: the solver only needs the mean, the covariance and the count.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Station {
    /// Label used in diagnostics ("pos_1", "x c.w.", a CSV station name...).
    pub label: String,
    /// Known input (gravity vector or rate vector) in the triad's units.
    pub truth: Vec3,
    /// Mean of the measurements.
    pub mean: Vec3,
    /// Sample covariance of the individual measurements (not of the mean), if known.
    pub cov: Option<Mat3>,
    /// Number of samples behind `mean` (≥ 1).
    pub n: usize,
    /// Mean temperature of the station, °C, if recorded.
    pub temp_c: Option<f64>,
}

impl Station {
    /// A station known only by its mean (e.g. the seed paper's tables): equal weighting.
    pub fn from_mean(label: impl Into<String>, truth: Vec3, mean: Vec3) -> Self {
        Station {
            label: label.into(),
            truth,
            mean,
            cov: None,
            n: 1,
            temp_c: None,
        }
    }

    /// A station from its summary statistics.
    pub fn from_summary(
        label: impl Into<String>,
        truth: Vec3,
        mean: Vec3,
        cov: Mat3,
        n: usize,
    ) -> Self {
        Station {
            label: label.into(),
            truth,
            mean,
            cov: Some(cov),
            n: n.max(1),
            temp_c: None,
        }
    }

    /// A station from raw samples (mean and sample covariance estimated; the covariance only
    /// from [`MIN_SAMPLES_FOR_COVARIANCE`] samples on). `None` for an empty slice.
    pub fn from_samples(label: impl Into<String>, truth: Vec3, samples: &[Vec3]) -> Option<Self> {
        let mut b = StationBuilder::new(label, truth);
        for s in samples {
            b.push(*s, None);
        }
        b.finish()
    }

    /// Builder-style temperature setter.
    pub fn with_temp(mut self, temp_c: f64) -> Self {
        self.temp_c = Some(temp_c);
        self
    }

    /// Covariance of the station mean (`cov / n`), if the sample covariance is known.
    pub fn mean_cov(&self) -> Option<Mat3> {
        let c = self.cov?;
        let n = self.n.max(1) as f64;
        let mut out = [[0.0; 3]; 3];
        for i in 0..3 {
            for j in 0..3 {
                out[i][j] = c[i][j] / n;
            }
        }
        Some(out)
    }
}

/// Streaming accumulator for a station (Welford's algorithm: numerically stable, O(1)
/// memory), so a gateway can feed samples as they arrive.
#[derive(Debug, Clone)]
pub struct StationBuilder {
    label: String,
    truth: Vec3,
    n: usize,
    mean: Vec3,
    m2: Mat3,
    temp_n: usize,
    temp_mean: f64,
}

impl StationBuilder {
    /// Start a station with a known truth.
    pub fn new(label: impl Into<String>, truth: Vec3) -> Self {
        StationBuilder {
            label: label.into(),
            truth,
            n: 0,
            mean: [0.0; 3],
            m2: [[0.0; 3]; 3],
            temp_n: 0,
            temp_mean: 0.0,
        }
    }

    /// Add one sample (and optionally its temperature).
    pub fn push(&mut self, sample: Vec3, temp_c: Option<f64>) {
        self.n += 1;
        let n = self.n as f64;
        let mut d = [0.0; 3];
        for k in 0..3 {
            d[k] = sample[k] - self.mean[k];
            self.mean[k] += d[k] / n;
        }
        for i in 0..3 {
            let d2 = sample[i] - self.mean[i];
            for j in 0..3 {
                self.m2[j][i] += d[j] * d2;
            }
        }
        if let Some(t) = temp_c {
            self.temp_n += 1;
            self.temp_mean += (t - self.temp_mean) / self.temp_n as f64;
        }
    }

    /// Number of samples so far.
    pub fn len(&self) -> usize {
        self.n
    }

    /// No samples yet?
    pub fn is_empty(&self) -> bool {
        self.n == 0
    }

    /// The station; `None` if no sample was pushed. The temperature is the mean of the
    /// temperatures given (if any sample had one).
    pub fn finish(self) -> Option<Station> {
        if self.n == 0 {
            return None;
        }
        let cov = if self.n >= MIN_SAMPLES_FOR_COVARIANCE {
            let d = (self.n - 1) as f64;
            let mut c = [[0.0; 3]; 3];
            for i in 0..3 {
                for j in 0..3 {
                    // Symmetrise: Welford's cross terms are symmetric up to rounding.
                    c[i][j] = 0.5 * (self.m2[i][j] + self.m2[j][i]) / d;
                }
            }
            Some(c)
        } else {
            None
        };
        Some(Station {
            label: self.label,
            truth: self.truth,
            mean: self.mean,
            cov,
            n: self.n,
            temp_c: (self.temp_n > 0).then_some(self.temp_mean),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn welford_matches_two_pass() {
        let samples: [Vec3; 6] = [
            [1.0, 2.0, 3.0],
            [1.5, 1.0, 2.5],
            [0.5, 2.5, 3.5],
            [1.2, 2.2, 2.9],
            [0.9, 1.7, 3.2],
            [1.1, 2.1, 3.1],
        ];
        let s = Station::from_samples("a", [0.0, 0.0, 1.0], &samples).unwrap();
        let n = samples.len() as f64;
        let mut mean = [0.0; 3];
        for x in &samples {
            for k in 0..3 {
                mean[k] += x[k] / n;
            }
        }
        for i in 0..3 {
            assert!((s.mean[i] - mean[i]).abs() < 1e-14);
            for j in 0..3 {
                let c: f64 = samples
                    .iter()
                    .map(|x| (x[i] - mean[i]) * (x[j] - mean[j]))
                    .sum::<f64>()
                    / (n - 1.0);
                assert!((s.cov.unwrap()[i][j] - c).abs() < 1e-14);
            }
        }
        assert_eq!(s.n, 6);
        let mc = s.mean_cov().unwrap();
        assert!((mc[0][0] - s.cov.unwrap()[0][0] / 6.0).abs() < 1e-16);
    }

    #[test]
    fn few_samples_give_no_covariance_and_temperature_is_averaged() {
        let mut b = StationBuilder::new("t", [1.0, 0.0, 0.0]);
        assert!(b.is_empty());
        b.push([1.0, 0.0, 0.0], Some(20.0));
        b.push([1.1, 0.0, 0.0], Some(22.0));
        assert_eq!(b.len(), 2);
        let s = b.finish().unwrap();
        assert!(s.cov.is_none());
        assert_eq!(s.temp_c, Some(21.0));
        assert!(StationBuilder::new("e", [0.0; 3]).finish().is_none());
    }
}
