"""Configuration, imported by its modules (this package re-exports nothing): frozen, validated settings
(:mod:`~geoloc.config.frozen`), the TOML presets (:mod:`~geoloc.config.presets`), the sections every preset
shares (:mod:`~geoloc.config.match`, :mod:`~geoloc.config.acceptance`, :mod:`~geoloc.config.cascade`) and the
protocol that gathers them (:mod:`~geoloc.config.protocol`). It imports only :mod:`geoloc.errors`."""
