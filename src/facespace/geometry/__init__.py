"""Geometry on triangle meshes (explicit vertex/triangle arrays in, arrays out)."""
from .mesh import (
                   boundary_loops,
                   cotangent_laplacian,
                   edges,
                   gradient_operator,
                   triangle_areas,
                   triangle_normals,
                   vertex_normals,
)

__all__ = ["boundary_loops", "cotangent_laplacian", "edges", "gradient_operator",
           "triangle_areas", "triangle_normals", "vertex_normals"]
