"""Identical sources give identical FMUs: the GUID is derived from the sources digest, the model
description carries no build time, the archive's entries no build date; and ``ssmm rerun`` says
"same FMUs" when only the archives' digests differ (their packed compiled code changes with
every build). Behavioural checks of the build and of rerun's summary, not of physics."""
import hashlib
import json
import uuid
import zipfile
from pathlib import Path
from xml.etree.ElementTree import Element, fromstring

from fmu_src import _model_description as md
from harness.fmu import build
from harness.studies import rerun


def _built_twice(tmp_path, name="signals"):
    """The FMU of ``name`` built from the same sources into two folders (without compiled code:
    the smallest FMU, no kernels to compile)."""
    script = build.find_scripts([name])[0]
    return [build.build_fmu(script, tmp_path / f"build{i}", validate=False, compiled=False) for i in (1, 2)]


def test_two_builds_of_the_same_sources_are_identical(tmp_path, monkeypatch):
    """Behaviour: byte-identical modelDescription.xml, the same GUID, which is the uuid5 of the
    manifest's sources digest, and byte-identical archives."""
    monkeypatch.delenv("SOURCE_DATE_EPOCH", raising=False)
    fmus = _built_twice(tmp_path)
    descriptions = [zipfile.ZipFile(f).read("modelDescription.xml") for f in fmus]
    assert descriptions[0] == descriptions[1]
    root = fromstring(descriptions[0])
    assert "generationDateAndTime" not in root.attrib  # no build time without SOURCE_DATE_EPOCH
    with zipfile.ZipFile(fmus[0]) as zf:
        manifest = json.loads(zf.read("resources/ssmm_fmu.json"))
        assert {info.date_time for info in zf.infolist()} == {build.ZIP_DATE}
    assert root.get("guid") == md.guid(manifest["model_identifier"], manifest["sources"])
    assert uuid.UUID(root.get("guid")).version == 5
    assert hashlib.sha256(fmus[0].read_bytes()).digest() == hashlib.sha256(fmus[1].read_bytes()).digest()


def test_guid_follows_the_sources_and_the_date_source_date_epoch(monkeypatch):
    """Behaviour: another sources digest or another FMU gives another GUID; SOURCE_DATE_EPOCH
    sets generationDateAndTime (0: the epoch itself, in UTC)."""
    assert md.guid("SsmmDynamics", "0123456789abcdef") == md.guid("SsmmDynamics", "0123456789abcdef")
    assert md.guid("SsmmDynamics", "0123456789abcdef") != md.guid("SsmmDynamics", "0123456789abcdee")
    assert md.guid("SsmmDynamics", "0123456789abcdef") != md.guid("SsmmDrivetrain", "0123456789abcdef")
    monkeypatch.setenv("SOURCE_DATE_EPOCH", "0")
    root = Element("fmiModelDescription", guid="x", generationDateAndTime="2026-01-01T00:00:00+00:00")
    md.reproducible(root, {"model_identifier": "SsmmDynamics", "sources": "0123456789abcdef"})
    assert root.get("generationDateAndTime") == "1970-01-01T00:00:00Z"
    assert root.get("guid") == md.guid("SsmmDynamics", "0123456789abcdef")


def test_rerun_says_same_fmus_when_only_the_archives_differ():
    """Behaviour: differing fmu_sha256 alone (a rebuild of the same sources) is "same FMUs" and
    not listed; a differing sources digest or GUID is "different FMUs" naming the component."""
    rebuilt = [("components.plant.fmu_sha256", "aa", "bb"), ("dependencies.numpy", "1.0", "2.0")]
    out = Path("out")
    text = rerun.summary(True, rebuilt, out)
    assert "same FMUs" in text and "fmu_sha256" not in text and "dependencies.numpy" in text
    assert "the provenance is the same" in rerun.summary(True, rebuilt[:1], out)
    edited = [("components.plant.fmu_sha256", "aa", "bb"), ("components.plant.sources_digest", "1", "2"),
              ("components.pid.guid", "g1", "g2")]
    text = rerun.summary(False, edited, out)
    assert "different FMUs: pid, plant" in text and "fmu_sha256" in text
