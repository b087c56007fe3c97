"""Print the installed packages whose versions differ from a constraints file.

CI installs the newest versions pyproject.toml allows; when one of them breaks the suite, this
list (printed before the tests) says which releases are new since the last green run.
"""

import sys
from importlib import metadata
from pathlib import Path


def pinned(path: Path) -> dict[str, str]:
    pins = {}
    for line in path.read_text().splitlines():
        line = line.split("#", 1)[0].strip()
        if "==" in line:
            name, version = line.split("==", 1)
            pins[name.strip().lower().replace("_", "-")] = version.strip()
    return pins


def main(path: str) -> int:
    pins = pinned(Path(path))
    installed = {d.metadata["Name"].lower().replace("_", "-"): d.version
                 for d in metadata.distributions() if d.metadata["Name"]}
    drift = [(name, pins[name], installed[name]) for name in sorted(pins)
             if name in installed and installed[name] != pins[name]]
    missing = sorted(set(pins) - set(installed))
    if not drift and not missing:
        print(f"versions: as in {path}")
        return 0
    print(f"versions that differ from {path} (last known green):")
    for name, old, new in drift:
        print(f"  {name}: {old} -> {new}")
    for name in missing:
        print(f"  {name}: {pins[name]} -> not installed")
    return 1


if __name__ == "__main__":
    sys.exit(main(sys.argv[1]))
