<?xml version="1.0"?>
<!--
  Model package of rcm-drake. Register it with
    parser.package_map().AddPackageXml("<repo>/models/package.xml")
  and load the models by URL, e.g. package://rcm_drake_models/iiwa14/iiwa14.sdf
  All models here were written for this project from published numbers
  (see docs and the comments at the top of each SDF); they use primitive
  geometry only, so they load offline with no mesh files.
-->
<package format="2">
  <name>rcm_drake_models</name>
  <version>0.1.0</version>
  <description>
    Robot, tool and trocar models of rcm-drake: KUKA LBR iiwa 14, UFACTORY
    xArm7, the paper's virtual 7-DoF arm, Franka Research 3, an ATI Gamma F/T
    sensor with an instrument drive, and a 3-DoF prismatic trocar (port) model;
    robots.yaml, the table of the built-in robots.
  </description>
  <maintainer email="maintainers@users.noreply.github.com">rcm-drake maintainers</maintainer>
  <license>BSD-3-Clause</license>
  <export>
  </export>
</package>
