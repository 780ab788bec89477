//! What a method has experienced: the transitions of every environment
//! assembled into episodes, each episode entering the [`Store`] when it
//! ends, and the demonstrations (if any) kept beside it. A method owns one;
//! its learners (SAC's batches, a world model's windows) sample from the
//! store it lends them, so that data flows one way: env -> loop -> method
//! -> store -> learners.

use mm_core::{Episode, Resumable, State, Transition};

use crate::{Error, Result, Store};

/// The store of a method, the episodes in progress and the demonstrations.
#[derive(Debug)]
pub struct Experience {
    store: Store,
    /// The episode in progress in each environment.
    open: Vec<Option<Episode>>,
    observed: u64,
    demos: Option<Store>,
}

impl Experience {
    /// Experience collected into `store` (empty or not).
    pub fn new(store: Store) -> Self {
        Self {
            store,
            open: Vec::new(),
            observed: 0,
            demos: None,
        }
    }

    /// Takes in one step of environments: each transition extends its
    /// environment's episode, and an episode that ends enters the store.
    pub fn observe(&mut self, transitions: &[Transition]) -> Result<()> {
        for t in transitions {
            if self.open.len() <= t.env_index {
                self.open.resize_with(t.env_index + 1, || None);
            }
            let episode =
                self.open[t.env_index].get_or_insert_with(|| Episode::start(t.obs.clone()));
            episode.push(t.action.clone(), t.reward, t.next_obs.clone(), t.info);
            self.observed += 1;
            if (t.terminated || t.truncated)
                && let Some(mut e) = self.open[t.env_index].take()
            {
                e.terminated = t.terminated;
                self.store.add(&e)?;
            }
        }
        Ok(())
    }

    /// Transitions observed so far (in the store or in episodes still
    /// open).
    pub fn observed(&self) -> u64 {
        self.observed
    }

    /// The store of finished episodes.
    pub fn store(&self) -> &Store {
        &self.store
    }

    /// The store, mutably (a world model reports its prediction errors
    /// back into it).
    pub fn store_mut(&mut self) -> &mut Store {
        &mut self.store
    }

    /// Demonstrations to sample beside the store; their sizes must match
    /// the store's. An empty store means none.
    pub fn set_demonstrations(&mut self, demos: Store) -> Result<()> {
        let (mine, theirs) = (self.store.config(), demos.config());
        if (mine.map_cells, mine.state_dim, mine.action_dim)
            != (theirs.map_cells, theirs.state_dim, theirs.action_dim)
        {
            return Err(Error::BadConfig(format!(
                "demonstrations of {} map cells, {} state values and {} action values do not fit an agent of {}, {} and {}",
                theirs.map_cells,
                theirs.state_dim,
                theirs.action_dim,
                mine.map_cells,
                mine.state_dim,
                mine.action_dim
            )));
        }
        self.demos = (!demos.is_empty()).then_some(demos);
        Ok(())
    }

    /// The demonstrations, if any.
    pub fn demonstrations(&self) -> Option<&Store> {
        self.demos.as_ref()
    }
}

impl Resumable for Experience {
    /// The store, the episodes in progress and the step count (the
    /// demonstrations are a cache a run reloads, not state).
    fn save_state(&self, prefix: &str, state: &mut State) -> mm_core::Result<()> {
        use mm_core::state::{Array, key};
        self.store.save_state(&key(prefix, "store"), state)?;
        state.put_u64(key(prefix, "observed"), self.observed);
        state.put_bools(
            key(prefix, "open"),
            &self.open.iter().map(Option::is_some).collect::<Vec<_>>(),
        );
        for (i, e) in self.open.iter().enumerate() {
            let Some(e) = e else { continue };
            let p = key(prefix, &format!("open.{i}"));
            state.put_observations(&key(&p, "obs"), &e.observations);
            state.put(
                key(&p, "actions"),
                Array::F32(e.actions.iter().flatten().copied().collect()),
            );
            state.put(key(&p, "rewards"), Array::F32(e.rewards.clone()));
            state.put_infos(&key(&p, "infos"), &e.infos);
        }
        Ok(())
    }

    fn load_state(&mut self, prefix: &str, state: &State) -> mm_core::Result<()> {
        use mm_core::state::{check_len, key};
        self.store.load_state(&key(prefix, "store"), state)?;
        self.observed = state.u64(&key(prefix, "observed"))?;
        let ad = self.store.config().action_dim;
        let mut open = Vec::new();
        for (i, present) in state.bools(&key(prefix, "open"))?.into_iter().enumerate() {
            if !present {
                open.push(None);
                continue;
            }
            let p = key(prefix, &format!("open.{i}"));
            let observations = state.observations(&key(&p, "obs"))?;
            let steps = observations.len().saturating_sub(1);
            let actions = state.f32s_len(&key(&p, "actions"), steps * ad)?;
            let rewards = state.f32s_len(&key(&p, "rewards"), steps)?.to_vec();
            let infos = state.infos(&key(&p, "infos"))?;
            check_len(&key(&p, "infos"), infos.len(), steps)?;
            open.push(Some(Episode {
                observations,
                actions: actions.chunks_exact(ad).map(<[f32]>::to_vec).collect(),
                rewards,
                infos,
                ..Episode::default()
            }));
        }
        self.open = open;
        Ok(())
    }
}
