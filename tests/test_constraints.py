"""The pinned dependency sets in constraints/ agree with the three pyproject.toml files (the
service's, envs/ and clients/; bash scripts/lock.sh).

constraints/lowest.txt is what the CI job scripts/lowest.sh installs: every floor they declare
must be the version pinned there, so that the lowest versions they allow are the ones tested.
constraints/image.txt is what the container image installs: the service without extras, which
has no torch.
"""

from __future__ import annotations

import re
import tomllib
from pathlib import Path

from packaging.markers import default_environment
from packaging.requirements import Requirement
from packaging.utils import canonicalize_name
from packaging.version import Version

ROOT = Path(__file__).resolve().parent.parent
REFRESH = "run `bash scripts/lock.sh` after changing a dependency in pyproject.toml"
# the platform both files are made for (scripts/lock.sh)
TARGET = {**default_environment(), "python_version": "3.11", "python_full_version": "3.11.0",
          "sys_platform": "linux", "platform_system": "Linux", "os_name": "posix"}  # fmt: skip


OURS = {"hula-envs", "hula-client", "hula-service"}
"""The distributions of this repository: taken from its folders, never pinned."""


def requirements(*, extras: bool) -> list[Requirement]:
    found = []
    for path in ("pyproject.toml", "envs/pyproject.toml", "clients/pyproject.toml"):
        toml = tomllib.loads((ROOT / path).read_text())
        project = toml["project"]
        own = toml.get("tool", {}).get("hula-service", {}).get("dependencies", [])
        found += [Requirement(r) for r in [*project.get("dependencies", []), *own]]
        if extras:
            for group in project.get("optional-dependencies", {}).values():
                found += [Requirement(r) for r in group]
    return [
        r
        for r in found
        if (r.marker is None or r.marker.evaluate(TARGET)) and canonicalize_name(r.name) not in OURS
    ]


def pins(name: str) -> dict[str, Version]:
    found = {}
    for line in (ROOT / "constraints" / name).read_text().splitlines():
        line = line.split("#", 1)[0].strip()
        if line:
            match = re.fullmatch(r"([A-Za-z0-9._-]+)==(\S+)", line)
            assert match, f"constraints/{name}: not a NAME==VERSION pin: {line!r}"
            found[canonicalize_name(match[1])] = Version(match[2])
    return found


def floor(req: Requirement) -> Version | None:
    bounds = [Version(s.version) for s in req.specifier if s.operator in (">=", "==", "~=")]
    return max(bounds) if bounds else None


def test_lowest_pins_every_floor_exactly() -> None:
    lowest = pins("lowest.txt")
    problems = []
    for req in requirements(extras=True):
        name = canonicalize_name(req.name)
        if name not in lowest:
            problems.append(f"{req}: not in constraints/lowest.txt")
        elif not req.specifier.contains(lowest[name], prereleases=True):
            problems.append(f"{req}: constraints/lowest.txt pins {lowest[name]}")
        elif (low := floor(req)) is None:
            problems.append(f"{req}: no lower bound (declare the lowest version tested)")
        elif lowest[name] != low:
            problems.append(
                f"{req}: the lowest version that resolves is {lowest[name]}, not {low}: "
                f"raise the floor to >={lowest[name]} (or rerun scripts/lock.sh)"
            )
    assert not problems, f"{REFRESH}:\n" + "\n".join(problems)


def test_image_pins_satisfy_pyproject() -> None:
    image = pins("image.txt")
    problems = [
        f"{req}: constraints/image.txt pins {image.get(canonicalize_name(req.name), 'nothing')}"
        for req in requirements(extras=False)
        if not req.specifier.contains(image.get(canonicalize_name(req.name), Version("0")), True)
    ]
    assert not problems, f"{REFRESH}:\n" + "\n".join(problems)


def test_torch_is_the_cpu_pin_and_not_in_the_image() -> None:
    setup = re.search(r'^TORCH="torch==(\S+)"$', (ROOT / "scripts/setup.sh").read_text(), re.M)
    assert setup
    lowest, image = pins("lowest.txt"), pins("image.txt")
    assert lowest["torch"] == Version(setup[1]), f"constraints/lowest.txt: {REFRESH}"
    assert "torch" not in image, "the image serves without torch: constraints/image.txt has it"
    for name, found in (("lowest.txt", lowest), ("image.txt", image)):
        cuda = sorted(p for p in found if re.fullmatch(r"nvidia-.*-cu\d+|triton", p))
        assert not cuda, f"constraints/{name} has CUDA packages: {cuda}"
        ours = sorted(OURS & set(found))
        assert not ours, f"constraints/{name} pins this repository's own distributions: {ours}"
