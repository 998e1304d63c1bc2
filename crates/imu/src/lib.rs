//! borelink sensor side: synthetic IMU on a rig, device stream parsers (VN-100)
