//! Observations: a robot-centric occupancy patch plus a flat state vector.

use serde::{Deserialize, Serialize};

use crate::{Error, Result};

/// Shape of an observation.
///
/// The map is a square, robot-centric occupancy patch of `map_side x map_side`
/// cells of `map_resolution` metres (30 x 30 at 0.1 m in the paper), stored
/// row-major with row 0 at the far edge ahead of the robot and the robot at the
/// centre heading "up". Environments without a map (a pendulum) use
/// `map_side = 0`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ObsSpec {
    /// Cells per side of the square occupancy patch (0 for no map).
    pub map_side: usize,
    /// Edge length of one cell in metres.
    pub map_resolution: f32,
    /// Length of the flat state vector.
    pub state_dim: usize,
}

impl ObsSpec {
    /// Number of map cells.
    pub fn map_len(&self) -> usize {
        self.map_side * self.map_side
    }

    /// Checks that `obs` has this shape.
    pub fn check(&self, obs: &Observation) -> Result<()> {
        check_len("occupancy map", self.map_len(), obs.map.len())?;
        check_len("state vector", self.state_dim, obs.state.len())
    }
}

pub(crate) fn check_len(what: &'static str, expected: usize, got: usize) -> Result<()> {
    if expected == got {
        Ok(())
    } else {
        Err(Error::Shape {
            what,
            expected,
            got,
        })
    }
}

/// One observation.
///
/// Map cells are occupancy values in `[0, 1]`: exactly 0 or 1 from a simulator,
/// probabilities when decoded by a world model.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
pub struct Observation {
    /// Occupancy patch, row-major, `map_side * map_side` values.
    pub map: Vec<f32>,
    /// State vector, `state_dim` values.
    pub state: Vec<f32>,
}

/// A batch of observations in two contiguous row-major arrays, the layout the
/// networks consume: `maps` is `[len, map_side, map_side]` and `states` is
/// `[len, state_dim]`.
#[derive(Debug, Clone, PartialEq)]
pub struct ObsBatch {
    spec: ObsSpec,
    len: usize,
    /// All maps, `len * map_len` values.
    pub maps: Vec<f32>,
    /// All state vectors, `len * state_dim` values.
    pub states: Vec<f32>,
}

impl ObsBatch {
    /// An empty batch with room for `capacity` observations.
    pub fn with_capacity(spec: ObsSpec, capacity: usize) -> Self {
        Self {
            spec,
            len: 0,
            maps: Vec::with_capacity(capacity * spec.map_len()),
            states: Vec::with_capacity(capacity * spec.state_dim),
        }
    }

    /// Builds a batch from its two arrays, checking their lengths.
    pub fn from_parts(spec: ObsSpec, maps: Vec<f32>, states: Vec<f32>) -> Result<Self> {
        let len = states
            .len()
            .checked_div(spec.state_dim)
            .or_else(|| maps.len().checked_div(spec.map_len()))
            .unwrap_or(0);
        check_len("batched maps", len * spec.map_len(), maps.len())?;
        check_len("batched state vectors", len * spec.state_dim, states.len())?;
        Ok(Self {
            spec,
            len,
            maps,
            states,
        })
    }

    /// Builds a batch by copying observations.
    pub fn from_observations<'a>(
        spec: ObsSpec,
        observations: impl IntoIterator<Item = &'a Observation>,
    ) -> Result<Self> {
        let mut batch = Self::with_capacity(spec, 0);
        for obs in observations {
            batch.push(obs)?;
        }
        Ok(batch)
    }

    /// The shape of each element.
    pub fn spec(&self) -> ObsSpec {
        self.spec
    }

    /// Number of observations.
    pub fn len(&self) -> usize {
        self.len
    }

    /// Whether the batch holds no observation.
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// Removes every observation, keeping the allocation.
    pub fn clear(&mut self) {
        self.len = 0;
        self.maps.clear();
        self.states.clear();
    }

    /// Appends a copy of `obs`.
    pub fn push(&mut self, obs: &Observation) -> Result<()> {
        self.spec.check(obs)?;
        self.maps.extend_from_slice(&obs.map);
        self.states.extend_from_slice(&obs.state);
        self.len += 1;
        Ok(())
    }

    /// Appends copies of every observation of `other` (of the same spec).
    pub fn extend_from(&mut self, other: &ObsBatch) -> Result<()> {
        if other.spec != self.spec {
            return Err(Error::OutOfRange {
                what: "appended batch's observation spec",
                value: format!("{:?}", other.spec),
                allowed: "the batch's own spec",
            });
        }
        self.maps.extend_from_slice(&other.maps);
        self.states.extend_from_slice(&other.states);
        self.len += other.len;
        Ok(())
    }

    /// The map of observation `i`. Panics if `i >= len()`.
    pub fn map(&self, i: usize) -> &[f32] {
        let n = self.spec.map_len();
        &self.maps[i * n..(i + 1) * n]
    }

    /// The state vector of observation `i`. Panics if `i >= len()`.
    pub fn state(&self, i: usize) -> &[f32] {
        let n = self.spec.state_dim;
        &self.states[i * n..(i + 1) * n]
    }

    /// Overwrites observation `i` with `obs`.
    pub fn set(&mut self, i: usize, obs: &Observation) -> Result<()> {
        self.spec.check(obs)?;
        if i >= self.len {
            return Err(Error::OutOfRange {
                what: "batch index",
                value: i.to_string(),
                allowed: "below the batch length",
            });
        }
        let (m, s) = (self.spec.map_len(), self.spec.state_dim);
        self.maps[i * m..(i + 1) * m].copy_from_slice(&obs.map);
        self.states[i * s..(i + 1) * s].copy_from_slice(&obs.state);
        Ok(())
    }

    /// A copy of observation `i` as an [`Observation`].
    pub fn get(&self, i: usize) -> Observation {
        Observation {
            map: self.map(i).to_vec(),
            state: self.state(i).to_vec(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn spec() -> ObsSpec {
        ObsSpec {
            map_side: 2,
            map_resolution: 0.1,
            state_dim: 3,
        }
    }

    #[test]
    fn batch_round_trips_observations() {
        let a = Observation {
            map: vec![0.0, 1.0, 1.0, 0.0],
            state: vec![1.0, 2.0, 3.0],
        };
        let b = Observation {
            map: vec![1.0; 4],
            state: vec![-1.0; 3],
        };
        let mut batch = ObsBatch::from_observations(spec(), [&a, &b]).expect("valid");
        assert_eq!(batch.len(), 2);
        assert_eq!(batch.get(0), a);
        assert_eq!(batch.state(1), &[-1.0; 3]);
        batch.set(0, &b).expect("valid");
        assert_eq!(batch.get(0), b);
        let parts =
            ObsBatch::from_parts(spec(), batch.maps.clone(), batch.states.clone()).expect("ok");
        assert_eq!(parts, batch);
    }

    #[test]
    fn wrong_shapes_are_errors() {
        let bad = Observation {
            map: vec![0.0; 3],
            state: vec![0.0; 3],
        };
        let mut batch = ObsBatch::with_capacity(spec(), 1);
        let err = batch.push(&bad).expect_err("map too short");
        assert!(err.to_string().contains("occupancy map"), "{err}");
        assert!(ObsBatch::from_parts(spec(), vec![0.0; 4], vec![0.0; 7]).is_err());
        assert!(batch.set(5, &Observation::default()).is_err());
    }
}
