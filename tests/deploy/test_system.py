"""deploy/system.toml is the one description of the system: what is derived from it is up to
date, and what is written in code agrees with it."""
from __future__ import annotations

import pytest

from schemas import keys
from services.orchestrator import demo, system, workflow
from services.orchestrator.system import SystemDescriptionError, load_system, render_supervisord, supervisord_path


@pytest.fixture(scope="module")
def described():
    return load_system()


def test_the_supervisord_configs_are_rendered_from_system_toml(described):
    for machine in described.machines:
        assert supervisord_path(machine).read_text() == render_supervisord(described, machine), (
            f"deploy/{machine}/supervisord.conf is stale: run `make supervisord`")


def test_each_program_reads_its_settings_file_and_every_machine_its_router(described):
    for name, entry in described.services.items():
        assert all(path.is_file() for path in entry.settings_paths), name
        conf = supervisord_path(entry.machine).read_text()
        flags = "".join(f"--settings %(ENV_HITL_REPO)s/deploy/{f} " for f in entry.settings)
        assert f"[program:{name}]" in conf and flags in conf, name
    for machine in described.machines.values():
        assert (system.DEPLOY_DIR / machine.router_config).is_file()


def test_the_key_module_names_exactly_the_services_some_process_holds(described):
    assert set(keys.SERVICES) == described.held()


def test_the_workflow_requires_what_the_orchestrator_needs(described):
    assert workflow.REQUIRED_SERVICES == frozenset(described.services["orchestrator"].needs)


def test_the_demo_starts_every_process_of_the_system(described):
    processes = demo.demo_processes(described)
    assert set(processes) == set(described.services)
    for name, (module_args, holds) in processes.items():
        entry = described.services[name]
        assert module_args[0] == entry.module and holds == entry.holds
        assert [module_args[i + 1] for i, a in enumerate(module_args) if a == "--settings"] == \
            [str(p) for p in entry.settings_paths]


@pytest.mark.parametrize("change, needle", [
    (lambda d: d["services"]["vision"].update(machine="laptop"), "services.vision.machine"),
    (lambda d: d["services"]["refine"].update(holds=["vision"]), "held by"),
    (lambda d: d["services"]["motion"].update(needs=["gripper"]), "services.motion.needs"),
    (lambda d: d["services"]["detect"].update(colour="red"), "colour"),
])
def test_an_inconsistent_description_is_refused_naming_the_entry(tmp_path, change, needle):
    import tomllib

    data = tomllib.loads(system.SYSTEM_FILE.read_text())
    change(data)
    path = tmp_path / "system.toml"
    path.write_text(_toml(data))
    with pytest.raises(SystemDescriptionError, match=needle):
        load_system(path)


def _toml(data: dict, prefix: str = "") -> str:
    """Enough TOML for the description's two levels of tables of strings and string lists."""
    import json

    lines, tables = [], []
    for key, value in data.items():
        if isinstance(value, dict):
            tables.append((key, value))
        else:
            lines.append(f"{key} = {json.dumps(value)}")
    out = ([f"[{prefix}]"] if prefix and lines else []) + lines
    for key, value in tables:
        out.append(_toml(value, f"{prefix}.{key}" if prefix else key))
    return "\n".join(out) + "\n"
