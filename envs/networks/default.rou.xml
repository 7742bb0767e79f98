<routes>
    <route id="route" edges="e0 e1 e2 e3 e4 e5 e6"/>
</routes>
