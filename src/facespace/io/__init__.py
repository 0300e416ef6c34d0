"""File input and output: meshes, point clouds, landmarks, database collections."""
from .atomic import atomic_path, save_npz, write_text
from .collections import collection_rows, read_file_collection, read_manifest
from .landmarks import read_landmarks, write_landmarks
from .meshes import Mesh, check_millimetres, read_mesh, write_mesh

__all__ = ["Mesh", "atomic_path", "check_millimetres", "collection_rows", "read_file_collection",
           "read_landmarks", "read_manifest", "read_mesh", "save_npz", "write_landmarks",
           "write_mesh", "write_text"]
