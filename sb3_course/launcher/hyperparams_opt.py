"""
The Optuna samplers of our algorithms for ``sb3-course train -optimize``, and the converters that turn a trial's
stored parameters back into constructor kwargs (``--trial-id``): the zoo keeps its own in
``rl_zoo3.hyperparams_opt``; our plugins give these (:mod:`sb3_course.launcher.plugins`, as any plugin gives its own)
and ``register_with_zoo()`` puts them beside the zoo's (``HYPERPARAMS_SAMPLER`` / ``HYPERPARAMS_CONVERTER``). torch is
imported by the converter that needs it: the launcher's ``--help`` imports none.
"""

from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from optuna.trial import BaseTrial

_NET_ARCH: dict[str, dict[str, list[int]]] = {
    "tiny": dict(pi=[64], vf=[64]),
    "small": dict(pi=[64, 64], vf=[64, 64]),
    "medium": dict(pi=[256, 256], vf=[256, 256]),
}


def convert_reinforce_params(sampled_params: dict[str, Any]) -> dict[str, Any]:
    """
    Convert the raw values stored in an optuna trial (``trial.params``) into REINFORCE constructor kwargs.
    Mirrors ``rl_zoo3.hyperparams_opt.convert_onpolicy_params`` (used by the zoo for ``--trial-id``).

    :param sampled_params: the trial's parameters, as sampled by ``sample_reinforce_params``
    :return: keyword arguments for ``REINFORCE``
    """
    from torch import nn

    hyperparams = sampled_params.copy()
    hyperparams["gamma"] = 1 - hyperparams.pop("one_minus_gamma")
    if "one_minus_baseline_decay" in hyperparams:
        hyperparams["baseline_decay"] = 1 - hyperparams.pop("one_minus_baseline_decay")
    net_arch = _NET_ARCH[hyperparams.pop("net_arch")]
    activation_fn = {"tanh": nn.Tanh, "relu": nn.ReLU, "elu": nn.ELU, "leaky_relu": nn.LeakyReLU}[
        hyperparams.pop("activation_fn")
    ]
    return {"policy_kwargs": {"net_arch": net_arch, "activation_fn": activation_fn}, **hyperparams}


def sample_reinforce_params(trial: "BaseTrial", n_actions: int, n_envs: int, additional_args: dict) -> dict[str, Any]:
    """
    Optuna sampler for REINFORCE hyperparameters (same signature as the zoo's samplers).

    :param trial: the optuna trial (``optuna.Trial`` or ``optuna.trial.FixedTrial``)
    :param n_actions: dimension of a continuous action space (0 for discrete), unused
    :param n_envs: number of parallel envs, unused
    :param additional_args: extra zoo arguments (HER settings), unused
    :return: keyword arguments for ``REINFORCE``
    """
    baseline = trial.suggest_categorical("baseline", ["none", "mean", "value"])
    sampled_params: dict[str, Any] = {
        "n_episodes": trial.suggest_categorical("n_episodes", [1, 2, 4, 8, 16, 32]),
        "one_minus_gamma": trial.suggest_float("one_minus_gamma", 0.0001, 0.03, log=True),
        "learning_rate": trial.suggest_float("learning_rate", 1e-5, 0.01, log=True),
        "baseline": baseline,
        "normalize_advantage": trial.suggest_categorical("normalize_advantage", [False, True]),
        "ent_coef": trial.suggest_float("ent_coef", 0.00000001, 0.1, log=True),
        "max_grad_norm": trial.suggest_float("max_grad_norm", 0.3, 5.0),
        "net_arch": trial.suggest_categorical("net_arch", ["tiny", "small", "medium"]),
        "activation_fn": trial.suggest_categorical("activation_fn", ["tanh", "relu"]),
    }
    # Conditional parameters: only sampled when the baseline uses them
    if baseline == "mean":
        sampled_params["one_minus_baseline_decay"] = trial.suggest_float("one_minus_baseline_decay", 0.001, 0.5, log=True)
    elif baseline == "value":
        sampled_params["n_value_epochs"] = trial.suggest_categorical("n_value_epochs", [1, 5, 10, 20])
    # Display true values
    trial.set_user_attr("gamma", 1 - sampled_params["one_minus_gamma"])
    return convert_reinforce_params(sampled_params)


def convert_fqi_params(sampled_params: dict[str, Any]) -> dict[str, Any]:
    """
    Convert the raw values stored in an optuna trial into FQI constructor kwargs.

    :param sampled_params: the trial's parameters, as sampled by ``sample_fqi_params``
    :return: keyword arguments for ``FQI``
    """
    hyperparams = sampled_params.copy()
    hyperparams["gamma"] = 1 - hyperparams.pop("one_minus_gamma")
    net_arch = {"tiny": [64], "small": [64, 64], "medium": [256, 256]}[hyperparams.pop("net_arch")]
    return {"policy_kwargs": {"net_arch": net_arch, "n_critics": hyperparams.pop("n_critics", 1)}, **hyperparams}


def sample_fqi_params(trial: "BaseTrial", n_actions: int, n_envs: int, additional_args: dict) -> dict[str, Any]:
    """
    Optuna sampler for FQI hyperparameters (same signature as the zoo's samplers): N, K, S, the regression and its damping.

    :param trial: the optuna trial
    :param n_actions: dimension of a continuous action space (0 for discrete), unused
    :param n_envs: number of parallel envs, unused
    :param additional_args: extra zoo arguments, unused
    :return: keyword arguments for ``FQI``
    """
    sampled_params: dict[str, Any] = {
        "train_freq": trial.suggest_categorical("train_freq", [250, 500, 1000, 2000, 5000]),
        "n_iterations": trial.suggest_categorical("n_iterations", [1, 2, 5, 10, 20]),
        "gradient_steps": trial.suggest_categorical("gradient_steps", [50, 100, 200, 500]),
        "batch_size": trial.suggest_categorical("batch_size", [64, 128, 256, 512]),
        "one_minus_gamma": trial.suggest_float("one_minus_gamma", 0.0001, 0.03, log=True),
        "learning_rate": trial.suggest_float("learning_rate", 1e-5, 0.01, log=True),
        "exploration_fraction": trial.suggest_float("exploration_fraction", 0.05, 0.5),
        "exploration_final_eps": trial.suggest_float("exploration_final_eps", 0.0, 0.2),
        "double_q": trial.suggest_categorical("double_q", [False, True]),
        "loss": trial.suggest_categorical("loss", ["huber", "mse"]),
        "iterate_averaging": trial.suggest_categorical("iterate_averaging", [0.0, 0.3, 0.5]),
        "net_arch": trial.suggest_categorical("net_arch", ["tiny", "small", "medium"]),
        "n_critics": trial.suggest_categorical("n_critics", [1, 2, 3]),
    }
    trial.set_user_attr("gamma", 1 - sampled_params["one_minus_gamma"])
    return convert_fqi_params(sampled_params)


def convert_tabular_params(sampled_params: dict[str, Any]) -> dict[str, Any]:
    """
    Convert the raw values stored in an optuna trial into QLearning / SARSA / ExpectedSARSA constructor kwargs.

    :param sampled_params: the trial's parameters, as sampled by ``sample_tabular_params``
    :return: keyword arguments for the tabular algorithms
    """
    hyperparams = sampled_params.copy()
    hyperparams["gamma"] = 1 - hyperparams.pop("one_minus_gamma")
    return {"policy_kwargs": {"initial_q": hyperparams.pop("initial_q")}, **hyperparams}


def sample_tabular_params(trial: "BaseTrial", n_actions: int, n_envs: int, additional_args: dict) -> dict[str, Any]:
    """
    Optuna sampler for the tabular TD methods (QLearning, SARSA, ExpectedSARSA), same signature as the zoo's samplers.

    :param trial: the optuna trial
    :param n_actions: dimension of a continuous action space (0 for discrete), unused
    :param n_envs: number of parallel envs, unused
    :param additional_args: extra zoo arguments, unused
    :return: keyword arguments for the tabular algorithms
    """
    sampled_params: dict[str, Any] = {
        "learning_rate": trial.suggest_float("learning_rate", 0.01, 1.0, log=True),
        "one_minus_gamma": trial.suggest_float("one_minus_gamma", 0.0001, 0.1, log=True),
        "exploration_fraction": trial.suggest_float("exploration_fraction", 0.05, 0.8),
        "exploration_initial_eps": trial.suggest_float("exploration_initial_eps", 0.1, 1.0),
        "exploration_final_eps": trial.suggest_float("exploration_final_eps", 0.0, 0.2),
        "initial_q": trial.suggest_categorical("initial_q", [0.0, 1.0]),
    }
    trial.set_user_attr("gamma", 1 - sampled_params["one_minus_gamma"])
    return convert_tabular_params(sampled_params)
