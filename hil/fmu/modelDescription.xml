<?xml version="1.0" encoding="UTF-8"?>
<fmiModelDescription
  fmiVersion="2.0"
  modelName="PieceFlight"
  guid="{3c5d9e0a-7b41-4f2e-9a1d-5e8c2b7f4a61}"
  description="Flight of one piece after the discharge edge in the x-z plane: gravity, quadratic air drag and an external (jet) force; fixed-step integration inside doStep, the acceleration held over each sub-step (gravity exact)"
  generationTool="flexsort (hand-written)"
  variableNamingConvention="flat"
  numberOfEventIndicators="0">

  <CoSimulation
    modelIdentifier="PieceFlight"
    canHandleVariableCommunicationStepSize="true"
    canBeInstantiatedOnlyOncePerProcess="false"
    canNotUseMemoryManagementFunctions="false"
    canGetAndSetFMUstate="true"
    canSerializeFMUstate="true">
    <SourceFiles>
      <File name="PieceFlight.c"/>
    </SourceFiles>
  </CoSimulation>

  <UnitDefinitions>
    <Unit name="N"><BaseUnit kg="1" m="1" s="-2"/></Unit>
    <Unit name="kg"><BaseUnit kg="1"/></Unit>
    <Unit name="kg/m"><BaseUnit kg="1" m="-1"/></Unit>
    <Unit name="m/s2"><BaseUnit m="1" s="-2"/></Unit>
    <Unit name="m"><BaseUnit m="1"/></Unit>
    <Unit name="m/s"><BaseUnit m="1" s="-1"/></Unit>
    <Unit name="s"><BaseUnit s="1"/></Unit>
  </UnitDefinitions>

  <DefaultExperiment startTime="0" stopTime="1" stepSize="0.001"/>

  <ModelVariables>
    <!-- index 1 --> <ScalarVariable name="Fx" valueReference="0" causality="input" variability="continuous" description="external (jet) force on the piece along x, held over each doStep">
      <Real unit="N" start="0"/></ScalarVariable>
    <!-- index 2 --> <ScalarVariable name="Fz" valueReference="1" causality="input" variability="continuous" description="external (jet) force on the piece along z (up), held over each doStep">
      <Real unit="N" start="0"/></ScalarVariable>
    <!-- index 3 --> <ScalarVariable name="mass" valueReference="2" causality="parameter" variability="fixed" initial="exact" description="mass of the piece">
      <Real unit="kg" start="1" min="0"/></ScalarVariable>
    <!-- index 4 --> <ScalarVariable name="drag_factor" valueReference="3" causality="parameter" variability="fixed" initial="exact" description="drag force = -drag_factor * |v| * v, i.e. 0.5 * air density * drag coefficient * frontal area">
      <Real unit="kg/m" start="0" min="0"/></ScalarVariable>
    <!-- index 5 --> <ScalarVariable name="g" valueReference="4" causality="parameter" variability="fixed" initial="exact" description="gravity (acts along -z)">
      <Real unit="m/s2" start="9.81"/></ScalarVariable>
    <!-- index 6 --> <ScalarVariable name="x0" valueReference="5" causality="parameter" variability="fixed" initial="exact" description="initial horizontal position of the centre (from the discharge edge)">
      <Real unit="m" start="0"/></ScalarVariable>
    <!-- index 7 --> <ScalarVariable name="z0" valueReference="6" causality="parameter" variability="fixed" initial="exact" description="initial height of the centre (above the belt surface)">
      <Real unit="m" start="0"/></ScalarVariable>
    <!-- index 8 --> <ScalarVariable name="vx0" valueReference="7" causality="parameter" variability="fixed" initial="exact" description="initial horizontal velocity">
      <Real unit="m/s" start="0"/></ScalarVariable>
    <!-- index 9 --> <ScalarVariable name="vz0" valueReference="8" causality="parameter" variability="fixed" initial="exact" description="initial vertical velocity">
      <Real unit="m/s" start="0"/></ScalarVariable>
    <!-- index 10 --> <ScalarVariable name="max_step" valueReference="9" causality="parameter" variability="fixed" initial="exact" description="largest internal step: doStep splits its interval into equal sub-steps no longer than this (0: one sub-step per doStep)">
      <Real unit="s" start="0.001" min="0"/></ScalarVariable>
    <!-- index 11 --> <ScalarVariable name="x" valueReference="10" causality="output" variability="continuous" initial="calculated" description="horizontal position of the centre">
      <Real unit="m"/></ScalarVariable>
    <!-- index 12 --> <ScalarVariable name="z" valueReference="11" causality="output" variability="continuous" initial="calculated" description="height of the centre">
      <Real unit="m"/></ScalarVariable>
    <!-- index 13 --> <ScalarVariable name="vx" valueReference="12" causality="output" variability="continuous" initial="calculated" description="horizontal velocity">
      <Real unit="m/s"/></ScalarVariable>
    <!-- index 14 --> <ScalarVariable name="vz" valueReference="13" causality="output" variability="continuous" initial="calculated" description="vertical velocity">
      <Real unit="m/s"/></ScalarVariable>
  </ModelVariables>

  <ModelStructure>
    <Outputs>
      <Unknown index="11" dependencies=""/>
      <Unknown index="12" dependencies=""/>
      <Unknown index="13" dependencies=""/>
      <Unknown index="14" dependencies=""/>
    </Outputs>
    <InitialUnknowns>
      <Unknown index="11" dependencies="6"/>
      <Unknown index="12" dependencies="7"/>
      <Unknown index="13" dependencies="8"/>
      <Unknown index="14" dependencies="9"/>
    </InitialUnknowns>
  </ModelStructure>

</fmiModelDescription>
