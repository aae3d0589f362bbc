"""The `marscoax` sub-commands and the process orchestration behind `demo`."""
