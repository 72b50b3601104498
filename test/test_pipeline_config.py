"""pipeline YAML -> process commands (no processes started): the default config, overrides,
params-file hand-off, remappings, disabled nodes, config errors."""
from types import SimpleNamespace

import pytest
import yaml

from cmlf_ros.tools import pipeline as pl


def opts(**kw):
    base = dict(bag=None, rate=None, record=None, record_topics=None, no_record=False, disable=None, grace_period=None)
    base.update(kw)
    return SimpleNamespace(**base)


def test_default_config_is_valid():
    doc = pl.load_config(pl.REPO / "src" / "cmlf_ros" / "config" / "pipeline.yaml")
    names = [n["name"] for n in doc["pipeline"]["nodes"]]
    assert names == ["superquadric_node", "mask_projector_node", "tactile_restructurer_node", "filter_node"]
    assert doc["parameters"]["/**"]["ros__parameters"]["use_sim_time"] is True
    assert doc["pipeline"]["record"]["topics"] == ["/object_properties"]
    # the default run stops 1 s after the filter published every step of the bag
    _, settings = pl.build_processes(doc, None, opts())
    assert settings.flush_complete_topic == "/object_properties" and settings.flush_settle == 1.0
    assert settings.flush_complete_bag == doc["pipeline"]["replay"]["bag"]


def test_build_processes(tmp_path, monkeypatch):
    monkeypatch.setattr(pl.config, "resolve_executable", lambda pkg, exe: [f"/x/{pkg}/{exe}"])
    doc = {
        "pipeline": {
            "grace_period": 1.0,
            "replay": {"bag": "b", "rate": 2, "wait_for_subscribers": ["/a"], "args": ["--delay", "1"]},
            "record": {"enabled": False, "output": "o"},
            "nodes": [
                {"name": "n1", "package": "p", "executable": "e1", "args": ["--foo"], "remappings": {"/in": "/x"}},
                {"name": "n2", "package": "p", "executable": "e2", "required": False},
                {"name": "n3", "enabled": False},
                {"name": "n4",
                 "command": ["python3", "s.py", "--ros-args", "--params-file", "{params_file}", "{name}"]},
            ],
        },
    }
    procs, settings = pl.build_processes(doc, "/tmp/params.yaml", opts(record="out", rate=0.0, disable=["n2"]))
    by = {p.name: p for p in procs}
    assert list(by) == ["n1", "n4", "record", "replay"]
    assert by["n1"].command == ["/x/p/e1", "--foo", "--ros-args", "-r", "__node:=n1", "-r", "/in:=/x",
                                "--params-file", "/tmp/params.yaml"]
    assert by["n4"].command == ["python3", "s.py", "--ros-args", "--params-file", "/tmp/params.yaml", "n4"]
    assert by["record"].command[:5] == ["/x/cmlf_ros/record", "-o", "out", "--topics", "/object_properties"]
    assert by["record"].stop_order > by["n1"].stop_order  # the recorder stops last
    assert by["replay"].command == ["/x/cmlf_ros/replay", "b", "--rate", "0.0", "--wait-for-subscribers", "/a",
                                    "--delay", "1", "--ros-args", "--params-file", "/tmp/params.yaml"]
    # with use_sim_time the replay also waits for the /clock subscriptions of those processes
    doc["parameters"] = {"/**": {"ros__parameters": {"use_sim_time": True}},
                         "n1": {"ros__parameters": {"use_sim_time": False}}}
    doc["pipeline"]["nodes"][3]["node_name"] = "n4"
    procs, _ = pl.build_processes(doc, "/tmp/params.yaml", opts(record="out", disable=["n2"]))
    replay = [p for p in procs if p.name == "replay"][0]
    assert replay.command[replay.command.index("--wait-for-subscribers") + 1:][:2] == ["/a", "/clock:2"]  # n4, record
    assert settings.grace_period == 1.0


@pytest.mark.parametrize("text, msg", [
    ("pipeline: [1]\n", "'pipeline' section"),
    ("pipeline: {}\nparameters: {n: {x: 1}}\n", "ros__parameters"),
    ("pipeline:\n  nodes: [{name: replay}]\n  replay: {bag: b}\n", "reserved"),
    ("pipeline:\n  nodes: [{name: a, command: []}]\n  replay: {bag: b}\n", "empty command"),
    ("pipeline:\n  replay: {}\n", "replay.bag is required"),
    ("pipeline:\n  replay: {bag: b}\n  record: {enabled: true}\n", "record.output"),
    ("pipeline: {nodes: [{name: a, package: no_such_pkg_xyz, executable: e}], replay: {bag: b}}\n", "not found"),
    ("pipeline:\n  replay: {bag: b}\n  flush: {topics: [/a], complete_topic: /b}\n",
     "complete_topic '/b' is not one of"),
    ("pipeline:\n  replay: {bag: b}\n  env: [A=1]\n", "pipeline.env: expected a mapping"),
    ("pipeline:\n  replay: {bag: b}\n  env: {A: [1, 2], B: x}\n", "pipeline.env: A: expected a string or number"),
])
def test_config_errors(tmp_path, text, msg):
    f = tmp_path / "c.yaml"
    f.write_text(text)
    with pytest.raises(pl.ConfigError, match=msg):
        doc = pl.load_config(f)
        pl.build_processes(doc, None, opts())


def test_source_tree_entry_points():
    cmd = pl.resolve_executable("cmlf_ros", "replay")
    assert cmd[0].endswith("replay") or "cmlf_ros.tools.replay" in " ".join(cmd)
    assert pl.source_entry_point("cmlf_ros", "pipeline") == "cmlf_ros.tools.pipeline:main"


def test_params_file_written_is_a_ros_params_file(tmp_path, capsys):
    cfg = tmp_path / "c.yaml"
    cfg.write_text(yaml.safe_dump({"pipeline": {"replay": {"bag": "b"}},
                                   "parameters": {"/**": {"ros__parameters": {"use_sim_time": True}}}}))
    assert pl.main(["--config", str(cfg), "--dry-run"]) == 0
    out = capsys.readouterr().out
    assert "--params-file" in out and "replay:" in out


def test_env_is_exported_to_the_children_unless_set(tmp_path, monkeypatch):
    cfg = tmp_path / "c.yaml"
    cfg.write_text("pipeline:\n  replay: {bag: b}\n  env: {CMLF_T_A: 67108864, CMLF_T_B: keep}\n")
    monkeypatch.delenv("CMLF_T_A", raising=False)
    monkeypatch.setenv("CMLF_T_B", "mine")
    doc = pl.load_config(cfg)
    assert doc["pipeline"]["env"] == {"CMLF_T_A": "67108864", "CMLF_T_B": "keep"}
    import os
    try:
        assert pl.apply_env(doc) == {"CMLF_T_A": "67108864"}
        assert os.environ["CMLF_T_A"] == "67108864" and os.environ["CMLF_T_B"] == "mine"   # the user's value wins
    finally:
        os.environ.pop("CMLF_T_A", None)
    # the shipped config sets glibc's malloc thresholds
    shipped = pl.load_config(pl.REPO / "src" / "cmlf_ros" / "config" / "pipeline.yaml")
    assert shipped["pipeline"]["env"]["MALLOC_TRIM_THRESHOLD_"] == "1073741824"
