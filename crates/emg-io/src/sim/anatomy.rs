//! The forearm model: where the finger muscles lie around the circumference, and which of them
//! each of the paper's 15 gestures uses.
//!
//! Angles are in degrees around the forearm at the electrode ring, 0 = ventral (palmar)
//! midline, positive toward the radial (thumb) side, 180 = dorsal midline. Positions, depths and
//! the finger-to-compartment map follow standard forearm anatomy (flexor digitorum superficialis
//! with per-finger compartments superficial on the ventral side, flexor digitorum profundus
//! deeper on the ulnar-ventral side, flexor pollicis longus deep radial-ventral, extensor
//! digitorum dorsal, the thumb's abductor / extensors radial-dorsal, and the wrist flexors at
//! the sides); see the emg-io crate docs for the sources.

/// Finger indices: thumb, index, middle, ring, little.
pub const THUMB: usize = 0;

/// One muscle (or finger compartment of a multi-tendon muscle).
#[derive(Debug, Clone, Copy)]
pub(crate) struct Muscle {
    pub name: &'static str,
    /// Angle around the forearm, degrees.
    pub angle: f64,
    /// Attenuation from depth (1 = superficial).
    pub depth: f64,
    /// Angular spread of its signal on the skin (volume conduction), degrees (1 sigma).
    pub spread: f64,
    /// Role.
    pub role: Role,
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) enum Role {
    /// Flexes finger `n` (0 = thumb) with this relative strength.
    Flexor(usize, f64),
    /// Extends finger `n`.
    Extensor(usize),
    /// Wrist flexor, co-contracts in a power grip.
    Wrist,
}

pub(crate) const MUSCLES: [Muscle; 18] = [
    Muscle { name: "FPL", angle: 35.0, depth: 0.6, spread: 30.0, role: Role::Flexor(0, 1.0) },
    Muscle { name: "APL/EPB", angle: 110.0, depth: 0.9, spread: 25.0, role: Role::Flexor(0, 0.45) },
    Muscle { name: "EPL", angle: 150.0, depth: 0.8, spread: 22.0, role: Role::Extensor(0) },
    Muscle { name: "FDS-index", angle: 8.0, depth: 1.0, spread: 22.0, role: Role::Flexor(1, 1.0) },
    Muscle { name: "FDS-middle", angle: -10.0, depth: 1.0, spread: 22.0, role: Role::Flexor(2, 1.0) },
    Muscle { name: "FDS-ring", angle: -26.0, depth: 1.0, spread: 22.0, role: Role::Flexor(3, 1.0) },
    Muscle { name: "FDS-little", angle: -42.0, depth: 0.9, spread: 22.0, role: Role::Flexor(4, 1.0) },
    Muscle { name: "FDP-index", angle: -35.0, depth: 0.6, spread: 30.0, role: Role::Flexor(1, 0.8) },
    Muscle { name: "FDP-middle", angle: -50.0, depth: 0.6, spread: 30.0, role: Role::Flexor(2, 0.8) },
    Muscle { name: "FDP-ring", angle: -63.0, depth: 0.6, spread: 30.0, role: Role::Flexor(3, 0.8) },
    Muscle { name: "FDP-little", angle: -76.0, depth: 0.6, spread: 30.0, role: Role::Flexor(4, 0.8) },
    Muscle { name: "EIP", angle: 158.0, depth: 0.7, spread: 22.0, role: Role::Extensor(1) },
    Muscle { name: "EDC-index", angle: 170.0, depth: 1.0, spread: 20.0, role: Role::Extensor(1) },
    Muscle { name: "EDC-middle", angle: 185.0, depth: 1.0, spread: 20.0, role: Role::Extensor(2) },
    Muscle { name: "EDC-ring", angle: 200.0, depth: 1.0, spread: 20.0, role: Role::Extensor(3) },
    Muscle { name: "EDM", angle: 218.0, depth: 0.9, spread: 20.0, role: Role::Extensor(4) },
    Muscle { name: "FCU", angle: -100.0, depth: 0.9, spread: 25.0, role: Role::Wrist },
    Muscle { name: "FCR", angle: 25.0, depth: 0.9, spread: 25.0, role: Role::Wrist },
];

/// Fingers flexed by each of the paper's 15 gestures (Table VI order).
pub(crate) const GESTURE_FINGERS: [[bool; 5]; 15] = [
    [true, false, false, false, false],
    [false, true, false, false, false],
    [false, false, true, false, false],
    [false, false, false, true, false],
    [false, false, false, false, true],
    [true, true, false, false, false],
    [true, false, true, false, false],
    [true, false, false, true, false],
    [true, false, false, false, true],
    [true, true, true, true, true],
    [false, true, true, false, false],
    [false, false, true, true, false],
    [false, false, false, true, true],
    [false, true, true, true, false],
    [false, false, true, true, true],
];

/// Nominal activation (fraction of maximum voluntary contraction) of every muscle for a
/// gesture: flexors of the flexed fingers, weaker "enslaved" activity of the neighbouring
/// compartments, extensors holding the other fingers straight, and wrist co-contraction in a
/// full hand close.
pub(crate) fn nominal_activation(gesture: usize) -> [f64; 18] {
    let fingers = GESTURE_FINGERS[gesture];
    let n_flexed = fingers.iter().filter(|f| **f).count();
    let level = if n_flexed == 1 { 0.55 } else { 0.45 };
    let mut a = [0.0; 18];
    for (m, muscle) in MUSCLES.iter().enumerate() {
        a[m] = match muscle.role {
            Role::Flexor(f, strength) => {
                if fingers[f] {
                    level * strength
                } else {
                    // Enslaving: a compartment next to a flexed finger (not the thumb) co-activates.
                    let near = f != THUMB && ((f > 1 && fingers[f - 1]) || (f < 4 && fingers[f + 1]));
                    if near {
                        0.12 * strength
                    } else {
                        0.02
                    }
                }
            }
            Role::Extensor(f) => {
                if fingers[f] {
                    0.02
                } else {
                    0.10
                }
            }
            Role::Wrist => {
                if n_flexed == 5 {
                    0.35
                } else {
                    0.04
                }
            }
        };
    }
    a
}
