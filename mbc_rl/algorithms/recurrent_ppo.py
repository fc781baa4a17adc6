"""PPO for a recurrent actor (MLith's GRU): the shared PPO core (ppo_base.py) on rsl-rl's recurrent minibatches.

rsl-rl's RolloutStorage keeps the actor's hidden state at every step; `recurrent_mini_batch_generator` cuts the
rollout into trajectories at the dones, pads them and hands each minibatch the hidden states its trajectories began
with, so the GRU is re-run over whole trajectories (masks) and a non-recurrent critic reads the unpadded samples.
"""

from __future__ import annotations

from mbc_rl.algorithms.ppo_base import BasePPO


class RecurrentPPO(BasePPO):
    """BasePPO whose minibatches are whole trajectories (needs a recurrent actor, e.g. rsl-rl's RNNModel)."""

    def __init__(self, actor, critic, storage, **ppo_kwargs) -> None:
        if not actor.is_recurrent:
            raise TypeError(f"RecurrentPPO needs a recurrent actor (is_recurrent), got {type(actor).__name__}; "
                            "a feed-forward actor trains with mbc_rl.algorithms.ppo_base:BasePPO")
        super().__init__(actor, critic, storage, **ppo_kwargs)

    def mini_batches(self):
        return self.storage.recurrent_mini_batch_generator(self.num_mini_batches, self.num_learning_epochs)
