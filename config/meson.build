# config/: rig presets and btfd.conf
