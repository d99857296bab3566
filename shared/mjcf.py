"""lxml builders for the parts every task's MJCF shares (header, assets, floor, light)."""

from __future__ import annotations

from lxml import etree

from shared.design_space import fmt


def sub(parent: etree._Element, tag: str, **attrs: object) -> etree._Element:
    """Append <tag> with attributes; floats and tuples are written exactly."""
    el = etree.SubElement(parent, tag)
    for key, value in attrs.items():
        if isinstance(value, tuple | list):
            el.set(key, fmt(*value))
        elif isinstance(value, float):
            el.set(key, repr(value))
        else:
            el.set(key, str(value))
    return el


def visual_assets(root: etree._Element, texrepeat: str = "60 60") -> None:
    asset = sub(root, "asset")
    sub(asset, "texture", builtin="gradient", height="100", rgb1="1 1 1", rgb2="0 0 0", type="skybox", width="100")
    sub(asset, "texture", builtin="flat", height="1278", mark="cross", markrgb="1 1 1", name="texgeom",
        random="0.01", rgb1="0.8 0.6 0.4", rgb2="0.8 0.6 0.4", type="cube", width="127")
    sub(asset, "texture", builtin="checker", height="100", name="texplane", rgb1="0 0 0", rgb2="0.8 0.8 0.8",
        type="2d", width="100")
    sub(asset, "material", name="MatPlane", reflectance="0.5", shininess="1", specular="1", texrepeat=texrepeat,
        texture="texplane")
    sub(asset, "material", name="geom", texture="texgeom", texuniform="true")


def floor_and_light(worldbody: etree._Element, z: float = 0.0, **floor_attrs: object) -> None:
    sub(worldbody, "light", cutoff="100", diffuse="1 1 1", dir="0 0 -1.3", directional="true", exponent="1",
        pos="0 0 1.3", specular=".1 .1 .1")
    attrs = {"conaffinity": "1", "condim": "3", "material": "MatPlane", "name": "floor", "pos": (0.0, 0.0, z),
             "size": "40 40 40", "type": "plane", "rgba": "0.5 0.5 0.5 1.0"}
    attrs.update(floor_attrs)
    sub(worldbody, "geom", **attrs)


def tracking_camera(body: etree._Element, pos: str = "0 -3 0.3", **attrs: object) -> None:
    if "quat" not in attrs and "xyaxes" not in attrs:
        attrs["xyaxes"] = "1 0 0 0 0 1"
    sub(body, "camera", name="track", mode="trackcom", pos=pos, **attrs)
