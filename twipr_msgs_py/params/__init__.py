"""One declarative parameter schema (`schema`) and the ROS 2 params-file format (`file`)."""
