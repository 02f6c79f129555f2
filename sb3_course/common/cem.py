"""The cross-entropy method (CEM) as an argmax over continuous actions, batched over states (QT-Opt, Kalashnikov 2018)."""

from collections.abc import Callable

import torch as th

#: the seed of the deterministic search (``predict(deterministic=True)`` of FQI's Box actions)
DETERMINISTIC_SEED = 0


def seeded_generator(device: th.device, seed: int = DETERMINISTIC_SEED) -> th.Generator:
    """
    :return: a new generator on ``device`` seeded with ``seed``: a search with it is a function of its inputs alone
        (the same states give the same actions) and draws nothing from the global generator
    """
    return th.Generator(device=device).manual_seed(seed)


def cem_maximize(
    q_function: Callable[[th.Tensor, th.Tensor], th.Tensor],
    batch_size: int,
    action_dim: int,
    device: th.device,
    iterations: int = 3,
    population: int = 64,
    elite_frac: float = 0.1,
    initial_std: float = 1.0,
    generator: th.Generator | None = None,
) -> tuple[th.Tensor, th.Tensor]:
    """
    Approximate ``argmax_a Q(s, a)`` over actions in ``[-1, 1]^action_dim`` for a batch of states with the
    cross-entropy method: sample ``population`` actions per state from ``N(mu, sigma)`` (clipped to the box), keep the
    ``elite_frac`` best under Q, refit ``mu`` and ``sigma`` to the elites; repeat ``iterations`` times.

    Every state is searched at once: one call of ``q_function`` per iteration on ``batch_size * population`` pairs.

    :param q_function: ``q_function(state_index, actions)`` -> Q-values, where ``state_index`` (n,) says which
        state of the batch each of the ``n`` actions (n, action_dim) belongs to
    :param batch_size: number of states
    :param action_dim: dimension of the (scaled) action space
    :param device: torch device of the search
    :param iterations: CEM iterations
    :param population: actions sampled per state and iteration
    :param elite_frac: fraction of the population kept as elites (at least one)
    :param initial_std: standard deviation of the first sampling distribution, centred at 0
    :param generator: torch random generator of the samples (None: the global one)
    :return: the best action found for every state (batch_size, action_dim) and its Q-value (batch_size,)
    """
    n_elites = max(1, round(elite_frac * population))
    mean = th.zeros(batch_size, action_dim, device=device)
    std = th.full((batch_size, action_dim), float(initial_std), device=device)
    state_index = th.arange(batch_size, device=device).repeat_interleave(population)
    best_actions = th.zeros(batch_size, action_dim, device=device)
    best_values = th.full((batch_size,), -th.inf, device=device)
    for _ in range(iterations):
        noise = th.randn(batch_size, population, action_dim, device=device, generator=generator)
        actions = (mean.unsqueeze(1) + std.unsqueeze(1) * noise).clamp(-1.0, 1.0)
        values = q_function(state_index, actions.reshape(-1, action_dim)).reshape(batch_size, population)
        elite_values, elite_index = values.topk(n_elites, dim=1)
        elites = actions.gather(1, elite_index.unsqueeze(-1).expand(-1, -1, action_dim))
        mean, std = elites.mean(dim=1), elites.std(dim=1, unbiased=False) + 1e-6
        # keep the best action ever sampled (the refitted mean is never evaluated)
        improved = elite_values[:, 0] > best_values
        best_values = th.where(improved, elite_values[:, 0], best_values)
        best_actions = th.where(improved.unsqueeze(1), elites[:, 0], best_actions)
    return best_actions, best_values
