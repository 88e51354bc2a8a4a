<?xml version="1.0" encoding="UTF-8"?>
<!--
  A small closed loop for tests/test_track.py, in TORCS's track format (version 4), written for
  these tests: three kinds of spiral (a curve whose radius runs from "radius" to "end radius"),
  as TORCS's track4.cpp builds them in constant-radius steps:
    a1  "profil steps" given: 4 steps, radii 20 to 40 m, 90 degrees in all;
    a2  no step count, a "profil steps length" of 10 m: int(30 m x 60 deg / 10 m) + 1 = 4 steps;
    a3  neither, and none in "Main Track": one step, an arc at the start radius (30 m) as long
        as the mean radius (45 m) x 20 degrees, so that it turns 30 degrees, not 20.
  Each half (a straight and the three spirals) turns 180 degrees to the left; two halves make
  a loop that closes exactly (the second is the first turned half way round).
-->
<params name="Spiral" type="param" mode="mw">
  <section name="Header">
    <attstr name="name" val="Spiral"/>
    <attstr name="category" val="road"/>
    <attnum name="version" val="4"/>
    <attstr name="description" val="A test loop of spirals"/>
  </section>
  <section name="Main Track">
    <attnum name="width" unit="m" val="10.0"/>
    <attstr name="surface" val="asphalt"/>
    <section name="Track Segments">
      <section name="s1">
        <attstr name="type" val="str"/>
        <attnum name="lg" unit="m" val="100.0"/>
      </section>
      <section name="a1">
        <attstr name="type" val="lft"/>
        <attnum name="radius" unit="m" val="20.0"/>
        <attnum name="end radius" unit="m" val="40.0"/>
        <attnum name="arc" unit="deg" val="90.0"/>
        <attstr name="profil" val="spline"/>
        <attnum name="profil steps" val="4"/>
      </section>
      <section name="a2">
        <attstr name="type" val="lft"/>
        <attnum name="radius" unit="m" val="40.0"/>
        <attnum name="end radius" unit="m" val="20.0"/>
        <attnum name="arc" unit="deg" val="60.0"/>
        <attnum name="profil steps length" unit="m" val="10.0"/>
      </section>
      <section name="a3">
        <attstr name="type" val="lft"/>
        <attnum name="radius" unit="m" val="30.0"/>
        <attnum name="end radius" unit="m" val="60.0"/>
        <attnum name="arc" unit="deg" val="20.0"/>
      </section>
      <section name="s2">
        <attstr name="type" val="str"/>
        <attnum name="lg" unit="m" val="100.0"/>
      </section>
      <section name="b1">
        <attstr name="type" val="lft"/>
        <attnum name="radius" unit="m" val="20.0"/>
        <attnum name="end radius" unit="m" val="40.0"/>
        <attnum name="arc" unit="deg" val="90.0"/>
        <attstr name="profil" val="spline"/>
        <attnum name="profil steps" val="4"/>
      </section>
      <section name="b2">
        <attstr name="type" val="lft"/>
        <attnum name="radius" unit="m" val="40.0"/>
        <attnum name="end radius" unit="m" val="20.0"/>
        <attnum name="arc" unit="deg" val="60.0"/>
        <attnum name="profil steps length" unit="m" val="10.0"/>
      </section>
      <section name="b3">
        <attstr name="type" val="lft"/>
        <attnum name="radius" unit="m" val="30.0"/>
        <attnum name="end radius" unit="m" val="60.0"/>
        <attnum name="arc" unit="deg" val="20.0"/>
      </section>
    </section>
  </section>
</params>
