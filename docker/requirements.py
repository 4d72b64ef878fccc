"""Print the requirements of the core install plus the given extras, one per line, from
pyproject.toml (the image installs dependencies before the code, so they stay cached while only
the code changes). ``--only-extras``: leave out the core's."""

import sys
import tomllib

args = sys.argv[1:]
only_extras = "--only-extras" in args
extras = [a for a in args if a != "--only-extras"]
with open("pyproject.toml", "rb") as f:
    project = tomllib.load(f)["project"]
core = [] if only_extras else project["dependencies"]
print("\n".join(core + [d for e in extras for d in project["optional-dependencies"][e]]))
