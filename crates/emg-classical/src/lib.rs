//! Classical EMG gesture classifiers: a window's features, then a Gaussian discriminant.
//!
//! - [`features`]: Hudgins' time-domain set and log-TD + channel covariance, computed as
//!   `emg_hand.classical` computes them (thresholds in mV), allocation-free per window.
//! - [`discriminant`]: LDA (one shared covariance) and QDA (one per class), with shrinkage
//!   towards the diagonal, fitted on nalgebra; scores become class posteriors by a softmax.
//! - [`model`]: a fitted model with what it was fitted on (classes in order, rate, units,
//!   window, hop, sources) and [`model::Runner`], which classifies a window into posteriors.
//! - [`file`]: the self-describing safetensors file, read under the same rules as hostile input.
//!
//! This crate depends on no other crate of the project: the daemon and the Python package put
//! it behind their model boundary.

pub mod discriminant;
pub mod error;
pub mod features;
pub mod file;
pub mod model;

pub use discriminant::{Classifier, Discriminant};
pub use error::{FitError, LoadError};
pub use features::{Extractor, FeatureSet, THRESHOLD_MV};
pub use model::{ClassicalModel, FitConfig, ModelInfo, Runner};
