<nodes>
    <node id="n0" x="0.000" y="0.000" type="priority"/>
    <node id="n1" x="600.000" y="0.000" type="priority"/>
    <node id="n2" x="936.588" y="183.879" type="priority"/>
    <node id="n3" x="1152.709" y="520.467" type="priority"/>
    <node id="n4" x="1503.309" y="641.864" type="priority"/>
    <node id="n5" x="1881.292" y="510.986" type="priority"/>
    <node id="n6" x="2269.845" y="536.928" type="priority"/>
    <node id="n7" x="2627.074" y="716.893" type="priority"/>
</nodes>
