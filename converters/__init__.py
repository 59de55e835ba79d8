"""Per-format converters. Each module registers its family on import (see converters.registry)."""
