"""p2p_mjx: point-to-point bipedal walking from displacement commands on MuJoCo MJX."""
import os as _os
import pathlib as _pathlib

__version__ = "0.1.0"

# robot_xml/ sits at the repository root (next to this package) in a source checkout; a wheel
# carries a copy inside the package. P2P_MJX_XML_DIR overrides both.
_PKG = _pathlib.Path(__file__).resolve().parent


def xml_dir() -> _pathlib.Path:
    env = _os.environ.get("P2P_MJX_XML_DIR")
    for cand in ([_pathlib.Path(env)] if env else []) + [_PKG.parent / "robot_xml", _PKG / "robot_xml"]:
        if (cand / "azureloong.xml").exists():
            return cand
    raise FileNotFoundError("robot_xml/azureloong.xml not found next to the p2p_mjx package "
                            "(set P2P_MJX_XML_DIR to the folder holding it)")
