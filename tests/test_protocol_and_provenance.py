import dataclasses
import json

import pytest
from test_grid import TINY

from manipforce_lite import provenance
from manipforce_lite.config import get_profile
from manipforce_lite.grid import GridSpec
from manipforce_lite.protocol import Protocol, ProtocolError, primary_contrasts, spec_sha256


def test_a_spec_round_trips_through_json():
    for spec in (TINY, GridSpec.from_profile(get_profile("full"))):
        again = GridSpec.from_dict(json.loads(json.dumps(dataclasses.asdict(spec))))
        assert again == spec
        assert spec_sha256(again) == spec_sha256(spec)
    with pytest.raises(ValueError, match=r"unknown grid spec fields \['n_tirals'\]"):
        GridSpec.from_dict({"tasks": ["gear_assembly"], "n_tirals": 3})


def test_the_protocol_names_the_contrasts_and_the_fields_that_differ(tmp_path):
    path = Protocol.for_spec(TINY).save(tmp_path / "protocol.json")
    protocol = Protocol.load(path)
    assert protocol.registered == "before"
    assert protocol.min_effect == 0.2
    assert "stratified" in protocol.test
    assert [c["method"] for c in primary_contrasts(TINY)] == ["rgb_only", "blind", "rgb_proprio", "no_embeddings", "ft_30hz"]
    protocol.check(TINY, path)
    protocol.check(TINY.for_task("gear_assembly"), path)  # one task's cells of it (the notebooks' grid)
    protocol.check(TINY.for_task("open_lid"), path)  # another task's at the registered sizes (chapter 08 on it)
    other = dataclasses.replace(TINY, n_trials=3, report_start=TINY.report_start + 100)
    with pytest.raises(ProtocolError, match=r"protocol.json: the grid differs from its protocol in n_trials: protocol 2, "
                                            r"grid 3; report_start: protocol 901000, grid 901100"):
        protocol.check(other, path)
    # A protocol edited by hand no longer matches its own hash.
    raw = json.loads(path.read_text())
    raw["grid"]["n_trials"] = 3
    path.write_text(json.dumps(raw))
    with pytest.raises(ProtocolError, match="the file was edited"):
        Protocol.load(path)
    with pytest.raises(ProtocolError, match="nowhere.json: no protocol file"):
        Protocol.load(tmp_path / "nowhere.json")
    with pytest.raises(ProtocolError, match="registered must be one of"):
        Protocol.for_spec(TINY, registered="later")


def test_report_trials_refuse_to_run_without_a_matching_protocol(tmp_path):
    from manipforce_lite.grid import Grid

    grid = Grid(TINY, tmp_path / "runs", results_dir=tmp_path / "results")
    with pytest.raises(ProtocolError, match=r"results/protocol.json: no protocol file"):
        grid.run(only="trials/expert", log=lambda line: None)
    with pytest.raises(ProtocolError, match="under a committed protocol"):
        Grid(TINY, tmp_path / "runs").run(only="trials/expert", log=lambda line: None)
    # Retired seeds: only an archive registered after the fact may report on them.
    retired = dataclasses.replace(TINY, report_start=900_000)
    Protocol.for_spec(retired).save(tmp_path / "retired.json")
    with pytest.raises(ProtocolError, match="are retired"):
        Grid(retired, tmp_path / "runs", protocol=tmp_path / "retired.json").run(only="trials/expert", log=lambda line: None)
    assert not (tmp_path / "runs" / "gear_assembly" / "trials").exists()  # nothing ran
    with pytest.raises(ValueError, match="must lie in one block"):
        dataclasses.replace(TINY, report_start=850_000)


def test_code_hashes_ignore_docstrings_and_comments_not_code(tmp_path, monkeypatch):
    module = tmp_path / "sim" / "tasks" / "toy.py"
    module.parent.mkdir(parents=True)
    monkeypatch.setattr(provenance, "CODE_GROUPS", {**provenance.CODE_GROUPS, "task": ("sim/tasks/{task}.py",)})
    monkeypatch.setattr(provenance, "__file__", str(tmp_path / "provenance.py"))

    def hashed(source: str) -> str:
        module.write_text(source)
        return provenance.code_hash("task", "toy")

    base = hashed('"""A toy."""\n\ndef f(x):\n    """Twice x."""\n    return 2 * x\n')
    assert hashed('"""A toy task, documented better."""\n\n\ndef f(x):  # doubles\n    """2x."""\n    return 2 * x\n') == base
    assert hashed('"""A toy."""\n\ndef f(x):\n    """Twice x."""\n    return 3 * x\n') != base
    with pytest.raises(ValueError, match="unknown code group 'physics'"):
        provenance.code_hash("physics")


def test_a_cell_records_its_commit_machine_and_code():
    from manipforce_lite.cells import KINDS

    groups = KINDS["trials"].code_groups
    record = provenance.provenance(groups, "gear_assembly")
    assert set(record) == {"commit", "dirty", "machine", "code"}
    assert set(record["code"]) == set(groups) == set(provenance.CODE_GROUPS)
    assert record["machine"]["cpu_count"] >= 1
    assert record["code"]["task"] != provenance.provenance(groups, "open_lid")["code"]["task"]
    assert record["code"]["sim"] == provenance.provenance(groups, "open_lid")["code"]["sim"]
    assert set(provenance.provenance(KINDS["train"].code_groups, "open_lid")["code"]) == {"data", "model"}


def test_a_protocol_written_before_a_spec_field_existed_still_loads_and_checks(tmp_path):
    """A field added to GridSpec since takes its default: the old file's hash is of what it holds."""
    import dataclasses as dc

    from manipforce_lite.config import PROFILES
    from manipforce_lite.grid import GridSpec
    from manipforce_lite.protocol import Protocol

    spec = GridSpec.from_profile(PROFILES["smoke"])
    old = Protocol.for_spec(spec)
    old = dc.replace(old, grid={k: v for k, v in old.grid.items() if k not in ("executor", "demo_noise")})
    path = old.save(tmp_path / "protocol.json")
    loaded = Protocol.load(path)
    loaded.check(spec)  # the defaults are the spec's
    with pytest.raises(ProtocolError, match="executor: protocol 'replan_8', grid 'official'"):
        loaded.check(dc.replace(spec, executor="official"))
