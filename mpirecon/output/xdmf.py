"""An XDMF sidecar for the HDF5 mesh (``mesh.h5`` -> ``mesh.xdmf``): the small XML file that
tells ParaView, VisIt and meshio where the vertices, triangles, normals and colours of the
``.h5`` lie, so they open it without converting. It points into the ``.h5`` by its file name,
so the two files must stay side by side."""

from __future__ import annotations

import os

from ..atomic import write_atomically


def xdmf_path(h5_path: str) -> str:
    return os.path.splitext(h5_path)[0] + ".xdmf"


def xdmf_text(h5_name: str, n_vertices: int, n_faces: int, with_colours: bool,
              with_classes: bool = False) -> str:
    def item(dataset, rows, width, number, precision):
        return (f'<DataItem Dimensions="{rows} {width}" NumberType="{number}" '
                f'Precision="{precision}" Format="HDF">{h5_name}:/{dataset}</DataItem>')

    attributes = [("normals", "Vector", item("normals", n_vertices, 3, "Float", 4))]
    if with_colours:
        attributes.append(("colors", "Vector", item("colors", n_vertices, 3, "UChar", 1)))
    if with_classes:
        attributes.append(("classification", "Scalar",
                           item("classification", n_vertices, 1, "UChar", 1)))
    lines = ['<?xml version="1.0" ?>',
             '<Xdmf Version="3.0">',
             "  <Domain>",
             '    <Grid Name="mesh" GridType="Uniform">',
             f'      <Topology TopologyType="Triangle" NumberOfElements="{n_faces}">',
             f"        {item('faces', n_faces, 3, 'Int', 8)}",
             "      </Topology>",
             '      <Geometry GeometryType="XYZ">',
             f"        {item('vertices', n_vertices, 3, 'Float', 8)}",
             "      </Geometry>"]
    for name, kind, data in attributes:
        lines += [f'      <Attribute Name="{name}" AttributeType="{kind}" Center="Node">',
                  f"        {data}", "      </Attribute>"]
    lines += ["    </Grid>", "  </Domain>", "</Xdmf>"]
    return "\n".join(lines) + "\n"


def write_xdmf(h5_path: str, n_vertices: int, n_faces: int, with_colours: bool,
               with_classes: bool = False) -> str:
    """The sidecar beside ``h5_path`` (written atomically); its path."""
    path = xdmf_path(h5_path)
    text = xdmf_text(os.path.basename(h5_path), n_vertices, n_faces, with_colours,
                     with_classes)

    def write(tmp):
        with open(tmp, "w") as fh:
            fh.write(text)

    write_atomically(path, write)
    return path
