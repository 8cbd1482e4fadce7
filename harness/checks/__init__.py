"""Diagnostics of a run or a task, beside training: the floors every curve is read against
(`reference`), the MPPI ceiling (`mppi`), VICE classifier quality (`vice`) and REDQ's
value bias (`value`). Each writes its result as data; none changes a run."""
