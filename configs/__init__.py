"""The apps' Hydra configs, shipped as the package `dropjax.configs` (`pkg://dropjax.configs`)."""


def compose(config_name: str, overrides=()):
    """The config `config_name` ('simulate', 'loop', 'replay', ...) with `overrides`, as the
    app composes it, for use outside a Hydra run (scripts, tests)."""
    from hydra import compose as hydra_compose
    from hydra import initialize_config_module

    with initialize_config_module(config_module="dropjax.configs", version_base="1.3"):
        return hydra_compose(config_name=config_name, overrides=list(overrides))
