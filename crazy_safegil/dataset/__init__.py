"""Flight datasets in the LeRobotDataset v3 layout: the format shared by the recorder and training.

`schema` names the columns; `store` writes episodes atomically (with a journal
for the one being recorded) and reads them back; `check` validates a folder.
"""
