"""The vertices' LiDAR classes in glTF: EXT_mesh_features feature IDs and an
EXT_structural_metadata property table, so that CesiumJS and the other 3D Tiles 1.1 readers
style and pick the mesh by class (``${code} === 6``: buildings).

A vertex's feature ID is its class code (0-255, ASPRS: surface/classes.py); the one property
table has a row per code, 256 rows, with the code (UINT8) and its ASPRS name (STRING). The
feature IDs are a vertex attribute ``_FEATURE_ID_0`` of unsigned bytes, each in 4 bytes (a
glTF vertex attribute's elements are 4-byte aligned)."""

from __future__ import annotations

import numpy as np

from ..surface.classes import class_name

CODES = 256
CLASS_NAME = "lidarClass"
FEATURE_STRIDE = 4  # bytes per vertex in the feature IDs' buffer view
ALIGN = 8  # the property table's buffer views start on 8 bytes (EXT_structural_metadata)


def feature_id_bytes(classes: np.ndarray | None, n_vertices: int) -> np.ndarray:
    """The vertices' feature IDs as ``FEATURE_STRIDE`` bytes each (the class, then padding);
    1 (unclassified) for a mesh without classes."""
    out = np.zeros((n_vertices, FEATURE_STRIDE), dtype=np.uint8)
    out[:, 0] = 1 if classes is None else np.asarray(classes, dtype=np.uint8)
    return out


def property_table_views() -> list[bytes]:
    """The table's binary columns: the codes, the names' UTF-8 text and its offsets."""
    names = [class_name(code).encode("utf-8") for code in range(CODES)]
    offsets = np.concatenate([[0], np.cumsum([len(n) for n in names])]).astype("<u4")
    return [np.arange(CODES, dtype=np.uint8).tobytes(), b"".join(names), offsets.tobytes()]


def metadata_extension(first_view: int) -> dict:
    """The root's EXT_structural_metadata: the class's schema and its property table, whose
    columns are buffer views ``first_view`` (codes), +1 (names) and +2 (name offsets)."""
    return {"schema": {"id": "mpirecon_lidar", "classes": {CLASS_NAME: {
                "name": "LiDAR class",
                "description": "the class of the points nearest the vertex (ASPRS LAS 1.4)",
                "properties": {
                    "code": {"description": "ASPRS class code", "type": "SCALAR",
                             "componentType": "UINT8", "required": True},
                    "name": {"description": "ASPRS class name", "type": "STRING",
                             "required": True}}}}},
            "propertyTables": [{"name": "LiDAR classes", "class": CLASS_NAME, "count": CODES,
                                "properties": {
                                    "code": {"values": first_view},
                                    "name": {"values": first_view + 1,
                                             "stringOffsets": first_view + 2,
                                             "stringOffsetType": "UINT32"}}}]}


def features_extension() -> dict:
    """A primitive's EXT_mesh_features: its feature IDs (attribute _FEATURE_ID_0), rows of
    the property table."""
    return {"featureIds": [{"featureCount": CODES, "attribute": 0, "propertyTable": 0,
                            "label": "classes"}]}
