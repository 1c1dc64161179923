//! SANS_FILTER: the estimator that runs, switchable while running. PURE.
//!
//! A switch hands the whole solution (attitude, velocity, position, current, biases, origin,
//! counters) from one filter to the other at the time of the last measurement, so the output
//! does not jump; only what one filter has and the other lacks (the Kalman filter's covariance)
//! starts afresh.

use super::{ComplementaryFilter, Estimator, FilterConfig, FilterKind, KalmanFilter, NavState};
use crate::measurement::Measurement;

/// The estimator chosen by [`FilterConfig::kind`].
#[derive(Debug, Clone)]
pub enum NavFilter {
    Complementary(Box<ComplementaryFilter>),
    Kalman(Box<KalmanFilter>),
}

impl NavFilter {
    pub fn new(cfg: FilterConfig) -> Self {
        match cfg.kind {
            FilterKind::Complementary => {
                NavFilter::Complementary(Box::new(ComplementaryFilter::new(cfg)))
            }
            FilterKind::Kalman => NavFilter::Kalman(Box::new(KalmanFilter::new(cfg))),
        }
    }

    /// The estimator running now.
    pub fn kind(&self) -> FilterKind {
        match self {
            NavFilter::Complementary(_) => FilterKind::Complementary,
            NavFilter::Kalman(_) => FilterKind::Kalman,
        }
    }

    fn inner(&self) -> &dyn Estimator {
        match self {
            NavFilter::Complementary(f) => f.as_ref(),
            NavFilter::Kalman(f) => f.as_ref(),
        }
    }

    fn inner_mut(&mut self) -> &mut dyn Estimator {
        match self {
            NavFilter::Complementary(f) => f.as_mut(),
            NavFilter::Kalman(f) => f.as_mut(),
        }
    }
}

impl Estimator for NavFilter {
    fn handle(&mut self, m: &Measurement) {
        self.inner_mut().handle(m)
    }

    fn state(&self) -> NavState {
        self.inner().state()
    }

    fn set_config(&mut self, cfg: FilterConfig) {
        if cfg.kind == self.kind() {
            return self.inner_mut().set_config(cfg);
        }
        let now = self.state();
        *self = match cfg.kind {
            FilterKind::Complementary => {
                NavFilter::Complementary(Box::new(ComplementaryFilter::from_state(cfg, &now)))
            }
            FilterKind::Kalman => NavFilter::Kalman(Box::new(KalmanFilter::from_state(cfg, &now))),
        };
    }

    fn begin_calibration(&mut self) {
        self.inner_mut().begin_calibration()
    }
}
