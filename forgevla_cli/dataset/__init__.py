"""The on-disk episodes/triplets format: atomic resumable writer, streaming reader, manifest."""

from forgevla_cli.dataset.reader import Dataset, EpisodeRecord, Sample, open_dataset
from forgevla_cli.dataset.writer import DatasetWriter

__all__ = ["Dataset", "DatasetWriter", "EpisodeRecord", "Sample", "open_dataset"]
