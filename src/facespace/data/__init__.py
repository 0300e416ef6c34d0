"""Central values: the template, face databases and the embedded default face kit."""
from .database import FaceDatabase, expression_label
from .exchange import export_database, import_database
from .kit import FaceKit, default_template, load_kit
from .template import Template

__all__ = ["FaceDatabase", "FaceKit", "Template", "default_template", "export_database",
           "expression_label", "import_database", "load_kit"]
