"""The ``pytest11`` entry point ``swing_hil``: pytest loads it in every session of an
environment with swing-hil installed, so it does nothing but add the ``swing-hil`` option
group and the ini key until the plugin is asked for, by any of::

    pytest -p swing_hil ...            # also with PYTEST_DISABLE_PLUGIN_AUTOLOAD=1
    pytest --hil ...
    [pytest]                           # pytest.ini (or [tool.pytest.ini_options])
    swing_hil = true

Then it registers :mod:`hil.testing.plugin` (the ``rig`` fixture, the ``hil`` marker, the
reports). ``-p no:swing_hil`` removes even the options. Only pytest is imported here.
"""

from __future__ import annotations

from typing import Any

#: the entry point's name (pyproject.toml, [project.entry-points.pytest11])
PLUGIN_NAME = "swing_hil"
#: the name the real plugin is registered under
RIG_PLUGIN = "swing_hil.rig"


def pytest_addoption(parser: Any) -> None:
    group = parser.getgroup("swing-hil", "swing-hil HIL rig (off unless enabled: -p swing_hil, "
                            "--hil or swing_hil = true in the ini file)")
    group.addoption("--hil", action="store_true", default=False,
                    help="enable the swing-hil plugin: the rig fixture, @pytest.mark.hil")
    group.addoption("--hil-interface", default=None, metavar="NAME",
                    help="python-can interface of the rig's bus (default swinghil: the "
                    "package's own, no hardware; socketcan for a real one)")
    group.addoption("--hil-channel", default=None, metavar="CHANNEL",
                    help="the bus channel (default: a fresh one per test, e.g. vcan0 with "
                    "--hil-interface socketcan)")
    group.addoption("--hil-realtime", action="store_true", default=False,
                    help="run rigs in real time (the plant in its own process) instead of "
                    "lockstep")
    group.addoption("--hil-mode", default=None, choices=("lockstep", "realtime", "external"),
                    help="how rigs run (hil.testing.rig.MODES): lockstep (default), realtime, "
                    "or external: only the plant here, the controller an ECU on "
                    "--hil-interface/--hil-channel")
    group.addoption("--hil-report", default=None, metavar="DIR",
                    help="write each rig test's figure, metrics and CAN log and an HTML "
                    "summary into DIR")
    parser.addini(PLUGIN_NAME, type="bool", default=False,
                  help="enable the swing-hil plugin (the rig fixture) for this project")


def enabled(config: Any) -> bool:
    """Was the plugin asked for (module docstring)?"""
    asked = config.getoption("plugins", None) or []
    return bool(PLUGIN_NAME in asked or config.getoption("hil", False)
                or config.getini(PLUGIN_NAME))


def enable(config: Any) -> None:
    """Register the plugin (once): what the options above ask for, and what a
    ``conftest.py`` calls from its ``pytest_configure`` to turn it on for its folder only
    (docs/testing.md, "Turning it on")."""
    if not config.pluginmanager.has_plugin(RIG_PLUGIN):
        from hil.testing import plugin

        config.pluginmanager.register(plugin, RIG_PLUGIN)


def pytest_configure(config: Any) -> None:
    if enabled(config):
        enable(config)
