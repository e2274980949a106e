# A fitted drag law from drag_law.yaml (written by dropjax-calibrate target=drag_law,
# or by hand in the same form): drag_law.file=PATH; sonde_type picks one type's law
# (null: the law of each sonde's own type in a replay, 'default' in a simulation).
kind: fitted
file: ???
sonde_type: null
