//! The daemon's services, each declared once: its name, its payload type, its publishers and the
//! buffers of its subscribers. A port is opened through its topic, so that a stage cannot open
//! `raw` with another payload or give one service two names.
//!
//! Buffers: the observer (live view, recorder, LSL outlets) runs at normal priority beside the
//! real-time stages and holds about 2.5 s of each service; a stage holds little, which bounds how
//! stale its input can get (DESIGN.md, "Without AVX-512: the AVX2 kernel, and a hop that fits").

use iceoryx2::prelude::ZeroCopySend;

use crate::payload::{Command, Control, HandState, Health, Prediction, RawFrames, Vote};

/// One service of an instance, `emg_hand/<instance>/<LEAF>`.
pub trait Topic {
    /// What it carries.
    type Payload: std::fmt::Debug + ZeroCopySend + 'static;
    /// The last part of its name.
    const LEAF: &'static str;
    /// Publishers it admits: one stage for every internal edge.
    const PUBLISHERS: usize;
    /// Messages an observer buffers (the largest subscriber buffer the service allows).
    const OBSERVER_BUFFER: usize;
    /// Messages a stage of the pipeline buffers.
    const STAGE_BUFFER: usize;
    /// Whether a wake-up event (`<LEAF>_ready`) is paired with it, notified after each send.
    const READY: bool;
}

macro_rules! topics {
    ($($(#[$doc:meta])* $name:ident: $payload:ty, $leaf:literal, publishers $p:expr, observer $o:expr, stage $s:expr, ready $r:expr;)*) => {
        $(
            $(#[$doc])*
            #[derive(Debug, Clone, Copy)]
            pub struct $name;

            impl Topic for $name {
                type Payload = $payload;
                const LEAF: &'static str = $leaf;
                const PUBLISHERS: usize = $p;
                const OBSERVER_BUFFER: usize = $o;
                const STAGE_BUFFER: usize = $s;
                const READY: bool = $r;
            }
        )*
    };
}

topics! {
    /// Raw samples, 20-frame chunks, from the source stage.
    Raw: RawFrames, "raw", publishers 1, observer 256, stage 64, ready true;
    /// A window's class probabilities, from the inference stage.
    Predictions: Prediction, "prediction", publishers 1, observer 256, stage 16, ready true;
    /// The voter's decision, from the decision stage.
    Votes: Vote, "vote", publishers 1, observer 256, stage 16, ready false;
    /// Finger commands, from the decision stage to the hand stage.
    Commands: Command, "command", publishers 1, observer 256, stage 16, ready true;
    /// What the hand did, every control period, from the hand stage.
    HandStates: HandState, "hand", publishers 1, observer 512, stage 16, ready false;
    /// Health and faults, one publisher per stage that reports.
    HealthReports: Health, "health", publishers 3, observer 64, stage 16, ready false;
    /// Reload requests from `daemon control`.
    Controls: Control, "control", publishers 4, observer 4, stage 4, ready false;
}
