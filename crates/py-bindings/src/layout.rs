//! PyTorch's weight layouts against the engine's canonical one, in one place: `Model.from_arrays
//! (layout="torch")`, `export.from_torch_state_dict` (PyTorch -> engine) and the training code
//! loading an engine file into PyTorch (engine -> PyTorch) all call these.
//!
//! | layer | PyTorch | canonical |
//! |---|---|---|
//! | Conv1d weight | `[out, in, k]` | `[k, in, out]` |
//! | Linear weight | `[out, in]` | `[in, out]` |
//! | the first Linear after a flatten | inputs in PyTorch's channel-major flatten order (`c * T + t` of an `[N, C, T]` activation) | channels-last order (`t * C + c`) |
//!
//! Biases are the same in both.

use emg_cnn::{LayerPlan, ModelSpec};

/// Which way a weight goes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Direction {
    /// PyTorch -> canonical.
    FromTorch,
    /// Canonical -> PyTorch.
    ToTorch,
}

/// What the tensor `layers.{i}.weight` is in the plan: a conv, a dense (with the `(time,
/// channels)` of the flatten in front of it, for the first dense after one), or neither.
enum Role {
    Conv,
    Dense { flatten: Option<(usize, usize)> },
}

fn role(plan: &[LayerPlan], i: usize) -> Option<Role> {
    match plan.get(i)? {
        LayerPlan::Conv(_) => Some(Role::Conv),
        LayerPlan::Dense(_) => {
            // The nearest layer before it that is not an identity (dropout).
            let before = plan[..i].iter().rev().find(|l| !matches!(l, LayerPlan::Identity));
            let flatten = match before {
                Some(LayerPlan::Flatten { .. }) => plan[..i].iter().rev().find_map(|l| match l {
                    LayerPlan::Conv(c) => Some((c.out_time, c.filters)),
                    _ => None,
                }),
                _ => None,
            };
            Some(Role::Dense { flatten })
        }
        _ => None,
    }
}

/// Converts the weight or bias `name` (`layers.{i}.weight` / `.bias`) of shape `shape` between
/// PyTorch's layout and the canonical one. Errors name the tensor and the shape.
pub fn convert(spec: &ModelSpec, name: &str, shape: &[usize], data: &[f32], dir: Direction) -> Result<(Vec<usize>, Vec<f32>), String> {
    let plan = spec.plan().map_err(|e| e.to_string())?;
    if !name.ends_with(".weight") {
        return Ok((shape.to_vec(), data.to_vec()));
    }
    let layer: Option<usize> = name.strip_prefix("layers.").and_then(|r| r.split('.').next()).and_then(|i| i.parse().ok());
    let Some(role) = layer.and_then(|i| role(&plan, i)) else {
        return Err(format!("tensor {name} does not belong to a conv1d or dense layer"));
    };
    let numel = shape.iter().product::<usize>();
    if numel != data.len() {
        return Err(format!("tensor {name}: shape {shape:?} holds {numel} values, {} given", data.len()));
    }
    let mut out = vec![0.0f32; data.len()];
    match (role, dir) {
        (Role::Conv, _) => {
            // [o, i, k] <-> [k, i, o]: the same index map read one way or the other.
            let &[a, i, b] = shape else {
                return Err(format!("tensor {name}: a conv1d weight must be 3-D, found {shape:?}"));
            };
            for x in 0..a {
                for y in 0..i {
                    for z in 0..b {
                        out[(z * i + y) * a + x] = data[(x * i + y) * b + z];
                    }
                }
            }
            Ok((vec![b, i, a], out))
        }
        (Role::Dense { flatten }, dir) => {
            let &[r, c] = shape else {
                return Err(format!("tensor {name}: a dense weight must be 2-D, found {shape:?}"));
            };
            // (torch out, torch in) and the canonical row of torch input j.
            let (o, n) = if dir == Direction::FromTorch { (r, c) } else { (c, r) };
            let row = |j: usize| match flatten {
                Some((t, ch)) if t * ch == n => (j % t) * ch + j / t, // c * T + t -> t * C + c
                _ => j,
            };
            if let Some((t, ch)) = flatten.filter(|(t, ch)| t * ch != n) {
                return Err(format!("tensor {name}: the dense layer after the flatten takes {n} inputs, the flatten gives {t} x {ch}"));
            }
            for a in 0..o {
                for j in 0..n {
                    let canonical = row(j) * o + a;
                    let torch = a * n + j;
                    match dir {
                        Direction::FromTorch => out[canonical] = data[torch],
                        Direction::ToTorch => out[torch] = data[canonical],
                    }
                }
            }
            Ok((if dir == Direction::FromTorch { vec![n, o] } else { vec![o, n] }, out))
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn torch_round_trip_and_the_flatten_order() {
        let spec = ModelSpec::table1();
        let plan = spec.plan().unwrap();
        for (i, p) in plan.iter().enumerate() {
            let shape = match p {
                LayerPlan::Conv(c) => vec![c.filters, c.in_channels, c.kernel],
                LayerPlan::Dense(d) => vec![d.units, d.inputs],
                _ => continue,
            };
            let n: usize = shape.iter().product();
            let torch: Vec<f32> = (0..n).map(|v| v as f32).collect();
            let name = format!("layers.{i}.weight");
            let (cs, canonical) = convert(&spec, &name, &shape, &torch, Direction::FromTorch).unwrap();
            let (ts, back) = convert(&spec, &name, &cs, &canonical, Direction::ToTorch).unwrap();
            assert_eq!((ts, back), (shape.clone(), torch.clone()), "{name}");
            if let (LayerPlan::Dense(d), Some(Role::Dense { flatten: Some((t, c)) })) = (p, role(&plan, i)) {
                // Torch input c * T + t of output unit 0 lands on canonical row t * C + c.
                let (tt, cc) = (1, 2);
                assert_eq!(canonical[(tt * c + cc) * d.units], torch[cc * t + tt], "{name}");
            }
        }
    }
}
