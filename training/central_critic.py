"""Centralized critic (MAPPO-style) for SB3 PPO: a shared actor on the local observation, a critic on the state.

The VecEnv adapter with ``central_state=True`` (:class:`training.vec_env.MultiAgentVecEnv`)
observes ``{"obs": the robot's own observation, "state": the task's privileged state()}``.
:class:`CentralCriticPolicy` reads ``"obs"`` in the actor and ``"obs"`` + ``"state"`` in the
critic (an agent-specific global state, as in MAPPO): the critic only shapes the advantages
during training, so privileged information never reaches an action. Acting needs no state
(:func:`actor_observation` fills it with zeros; the actions do not depend on it, tested).

With the team reward every robot of a copy gets the same return, so the state-conditioned value
is the team's value: the credit a robot that stops as a beacon earns through its teammates'
accuracy reaches its advantage without the noise of guessing the team's state from one robot's view.
"""

from __future__ import annotations

from typing import Any

import gymnasium
import numpy as np
import torch as th
from stable_baselines3.common.policies import ActorCriticPolicy
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor

ACTOR_KEYS = ("obs",)
CRITIC_KEYS = ("obs", "state")


class KeysExtractor(BaseFeaturesExtractor):
    """Concatenates the named entries of a ``Dict`` observation (and nothing else)."""

    def __init__(self, observation_space: gymnasium.spaces.Dict, keys: tuple[str, ...]) -> None:
        missing = [k for k in keys if k not in observation_space.spaces]
        if missing:
            raise ValueError(f"observation space has no entries {missing}; it has {list(observation_space.spaces)}")
        sizes = [int(np.prod(observation_space[k].shape or ())) for k in keys]
        super().__init__(observation_space, sum(sizes))
        self.keys = keys

    def forward(self, observations: dict[str, th.Tensor]) -> th.Tensor:
        return th.cat([th.flatten(observations[k], start_dim=1) for k in self.keys], dim=1)


class TwoInputMlpExtractor(th.nn.Module):
    """Separate actor and critic MLPs with their own input sizes (SB3's ``MlpExtractor`` has one)."""

    def __init__(self, actor_dim: int, critic_dim: int, pi: list[int], vf: list[int], activation_fn: type[th.nn.Module]) -> None:
        super().__init__()
        self.policy_net, self.latent_dim_pi = _mlp(actor_dim, pi, activation_fn)
        self.value_net, self.latent_dim_vf = _mlp(critic_dim, vf, activation_fn)

    def forward(self, features: tuple[th.Tensor, th.Tensor]) -> tuple[th.Tensor, th.Tensor]:
        return self.forward_actor(features[0]), self.forward_critic(features[1])

    def forward_actor(self, features: th.Tensor) -> th.Tensor:
        return self.policy_net(features)  # type: ignore[no-any-return]

    def forward_critic(self, features: th.Tensor) -> th.Tensor:
        return self.value_net(features)  # type: ignore[no-any-return]


def _mlp(in_dim: int, sizes: list[int], activation_fn: type[th.nn.Module]) -> tuple[th.nn.Sequential, int]:
    layers: list[th.nn.Module] = []
    for size in sizes:
        layers += [th.nn.Linear(in_dim, size), activation_fn()]
        in_dim = size
    return th.nn.Sequential(*layers), in_dim


class CentralCriticPolicy(ActorCriticPolicy):
    """PPO policy: actor on ``obs`` only, critic on ``obs`` and ``state`` (see the module docstring).

    ``net_arch`` as SB3's (a list for both nets or ``{"pi": [...], "vf": [...]}``).
    """

    def __init__(self, observation_space: gymnasium.spaces.Dict, *args: Any, **kwargs: Any) -> None:
        if not isinstance(observation_space, gymnasium.spaces.Dict):
            raise TypeError(
                f"CentralCriticPolicy needs a Dict observation with 'obs' and 'state' (MultiAgentVecEnv(central_state=True)), "
                f"got {observation_space}"
            )
        kwargs.update(features_extractor_class=KeysExtractor, share_features_extractor=False)
        kwargs.setdefault("features_extractor_kwargs", {"keys": ACTOR_KEYS})
        super().__init__(observation_space, *args, **kwargs)

    def make_features_extractor(self) -> BaseFeaturesExtractor:
        # SB3 builds the actor's extractor first and the critic's second (share_features_extractor=False);
        # BaseModel sets ``features_extractor = None`` before, so an attribute check cannot tell them apart.
        made = getattr(self, "_extractors_made", 0)
        self._extractors_made = made + 1
        return KeysExtractor(self.observation_space, ACTOR_KEYS if made == 0 else CRITIC_KEYS)  # type: ignore[arg-type]

    def _build_mlp_extractor(self) -> None:
        arch = self.net_arch
        pi, vf = (arch.get("pi", []), arch.get("vf", [])) if isinstance(arch, dict) else (list(arch), list(arch))
        self.mlp_extractor = TwoInputMlpExtractor(  # type: ignore[assignment]
            self.pi_features_extractor.features_dim, self.vf_features_extractor.features_dim, pi, vf, self.activation_fn
        )


def actor_observation(observation_space: gymnasium.spaces.Space, observations: np.ndarray) -> Any:
    """What a policy's ``predict`` takes for a batch of local ``observations``: the batch itself, or for a
    centralized-critic policy ``{"obs": batch, "state": zeros}`` (the actor never reads the state)."""
    if not isinstance(observation_space, gymnasium.spaces.Dict):
        return observations
    state_shape = tuple(observation_space["state"].shape or ())
    return {"obs": observations, "state": np.zeros((len(observations), *state_shape), dtype=np.float32)}
