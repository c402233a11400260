"""Prefilled transitions that stay in an SB3 DQN's replay buffer, a fixed share of every batch drawn from them, and
DQfD's large-margin loss on them.

A replay buffer prefilled with a teacher's transitions (demos, or a planner's drives under the learned reward) loses
them to uniform sampling as the agent's own transitions pile up, and to overwriting once the buffer wraps. Two remedies
from the learning-from-demonstrations literature, for an otherwise unmodified SB3 ``DQN``:

- :class:`KeptPrefixReplayBuffer` (``share``): the prefilled rows are never overwritten, and each batch draws
  ``round(share · batch_size)`` of its rows from them, the rest from the agent's own (RLPD's "symmetric sampling" at
  ``share = 0.5``, Ball et al. 2023). ``share = 0``: rows drawn uniformly over the whole buffer, as SB3 does.
- :class:`MarginDQN` (``margin``): after each of DQN's own gradient steps, one more on a batch of prefilled rows with
  DQfD's supervised large-margin loss (Hester et al. 2018, eq. 2),

  ``J_E(Q) = mean over (s, a_E) of [ max_a (Q(s, a) + m · 1[a ≠ a_E]) − Q(s, a_E) ]``,

  which is zero only where the teacher's action beats every other by at least ``m``. Q-learning alone leaves the
  action gaps of a short-discount reward small (under a learned highway reward at γ 0.8, a median of about a fifth of
  one step's reward), so its greedy policy took the teacher's action on only 32 % of the teacher's own states; the margin
  makes it imitate there while TD learning values everything else. DQfD adds ``J_E`` to the TD loss in one step; here
  it is a second step with the same optimiser, which leaves SB3's ``DQN.train`` untouched.
- :meth:`MarginDQN.pretrain`: DQfD's pre-training phase, gradient steps on the kept rows alone (TD and margin losses,
  the target network copied every ``target_update_interval`` steps) before the agent takes its first step, so that it
  starts out driving like its teacher instead of at random.

SB3 and torch are imported with this module (it subclasses SB3's classes); highway-env never is.
"""

from __future__ import annotations

import numpy as np
import torch as th
from stable_baselines3 import DQN
from stable_baselines3.common.buffers import ReplayBuffer


class KeptPrefixReplayBuffer(ReplayBuffer):
    """An SB3 ``ReplayBuffer`` whose first rows, marked with :meth:`keep`, are never overwritten, with a fixed share of
    every batch drawn from them.

    Args:
        share: the fraction of each batch drawn from the kept rows, in [0, 1); 0 (default): uniform over the buffer.
        *args / **kwargs: ``ReplayBuffer``'s (``optimize_memory_usage`` is refused: it stores ``next_obs`` in the row
            after, which a kept prefix would cut).
    """

    def __init__(self, *args, share: float = 0.0, **kwargs):
        if kwargs.get("optimize_memory_usage"):
            raise ValueError("a kept prefix needs optimize_memory_usage=False")
        if not (isinstance(share, (int, float)) and 0 <= share < 1):
            raise ValueError(f"share must be in [0, 1), got {share!r}")
        super().__init__(*args, **kwargs)
        self.share, self.n_kept = float(share), 0

    def keep(self) -> int:
        """Mark the rows added so far as kept; returns their number (at least one row of the buffer stays free)."""
        if self.full or self.pos >= self.buffer_size - 1:
            raise ValueError(f"the prefilled rows ({self.buffer_size if self.full else self.pos}) leave no room in the "
                             f"buffer ({self.buffer_size} rows) for the agent's own transitions")
        self.n_kept = self.pos
        return self.n_kept

    def add(self, *args, **kwargs) -> None:
        super().add(*args, **kwargs)
        if self.full and self.pos == 0:
            self.pos = self.n_kept  # wrap past the kept rows

    def sample_kept(self, batch_size: int, env=None):
        """A batch of kept rows only."""
        if not self.n_kept:
            raise ValueError("no rows are kept: prefill the buffer and call keep() first")
        return self._get_samples(np.random.randint(0, self.n_kept, size=batch_size), env=env)

    def sample(self, batch_size: int, env=None):
        upper = self.buffer_size if self.full else self.pos
        if not self.share or not self.n_kept:
            return self._get_samples(np.random.randint(0, upper, size=batch_size), env=env)
        k = batch_size if upper <= self.n_kept else int(round(self.share * batch_size))
        inds = np.concatenate([np.random.randint(0, self.n_kept, size=k),
                               np.random.randint(self.n_kept, max(upper, self.n_kept + 1), size=batch_size - k)])
        return self._get_samples(inds, env=env)


def margin_loss(q_values: th.Tensor, actions: th.Tensor, margin: float) -> th.Tensor:
    """DQfD's large-margin loss ``mean[max_a (Q(s, a) + margin · 1[a ≠ a_E]) − Q(s, a_E)]`` of a batch of Q-values
    (``[batch, n_actions]``) and the teacher's actions (``[batch]`` or ``[batch, 1]``)."""
    a = actions.long().reshape(-1, 1)
    bonus = th.full_like(q_values, float(margin)).scatter_(1, a, 0.0)
    return ((q_values + bonus).max(dim=1).values - q_values.gather(1, a).squeeze(1)).mean()


class MarginDQN(DQN):
    """SB3's ``DQN`` with one more gradient step per step of its own, on DQfD's large-margin loss (:func:`margin_loss`)
    over a batch of the kept rows of its :class:`KeptPrefixReplayBuffer`. ``margin`` (set after construction, in the
    units of the rewards the agent is trained on) 0: plain DQN. A saved model loads as a ``DQN``."""

    margin: float = 0.0

    def train(self, gradient_steps: int, batch_size: int = 100) -> None:
        super().train(gradient_steps=gradient_steps, batch_size=batch_size)
        if not self.margin or not getattr(self.replay_buffer, "n_kept", 0):
            return
        losses = []
        for _ in range(gradient_steps):
            data = self.replay_buffer.sample_kept(batch_size, env=self._vec_normalize_env)
            loss = margin_loss(self.q_net(data.observations), data.actions, self.margin)
            losses.append(loss.item())
            self.policy.optimizer.zero_grad()
            loss.backward()
            th.nn.utils.clip_grad_norm_(self.policy.parameters(), self.max_grad_norm)
            self.policy.optimizer.step()
        self.logger.record("train/margin_loss", float(np.mean(losses)))

    def pretrain(self, gradient_steps: int) -> int:
        """DQfD's pre-training: ``gradient_steps`` steps of :meth:`train` (TD on the buffer, which holds only the kept
        rows yet, then the margin step) before any interaction, the target network copied every
        ``target_update_interval`` steps. Call after the buffer is prefilled and kept, before ``learn``. Returns the
        steps taken."""
        if not isinstance(gradient_steps, int) or gradient_steps < 0:
            raise ValueError(f"gradient_steps must be an int ≥ 0, got {gradient_steps!r}")
        if gradient_steps and not getattr(self.replay_buffer, "n_kept", 0):
            raise ValueError("pretrain needs kept rows: prefill the KeptPrefixReplayBuffer and call keep() first")
        if self.replay_buffer.size() > self.replay_buffer.n_kept:
            raise ValueError("pretrain runs before the agent's own transitions: the buffer already holds some")
        from stable_baselines3.common.logger import configure
        from stable_baselines3.common.utils import polyak_update

        if not hasattr(self, "_logger"):
            self._logger = configure(None, [])  # learn() sets its own; set_logger would stop it doing so
        interval = max(int(self.target_update_interval), 1)
        done = 0
        while done < gradient_steps:
            n = min(interval, gradient_steps - done)
            self.train(gradient_steps=n, batch_size=self.batch_size)
            done += n
            polyak_update(self.q_net.parameters(), self.q_net_target.parameters(), self.tau)
            polyak_update(self.batch_norm_stats, self.batch_norm_stats_target, 1.0)
        return done
