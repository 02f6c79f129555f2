"""Checks of hyperparameters, with errors that name the bad value and what is accepted."""


def require(model: object, condition: bool, name: str, accepted: str) -> None:
    """
    :param model: the algorithm, holding the hyperparameter as an attribute
    :param condition: whether the value is valid
    :param name: the hyperparameter's name
    :param accepted: what is accepted, e.g. ``"an integer >= 1"``
    :raises ValueError: naming the hyperparameter, its value and what is accepted, unless ``condition`` holds
    """
    if not condition:
        raise ValueError(f"Invalid {name}={getattr(model, name)!r}: expected {accepted}")
