// Unit tests of driving VRM expressions, on a stand-in for three-vrm's VRM object.
import assert from 'node:assert/strict';
import { test } from 'node:test';
import { VrmDriver } from '../src/VrmDriver.js';

function vrm( names ) {

	const values = new Map( names.map( ( n ) => [ n, 0 ] ) );
	return {
		scene: { traverse: () => {} },
		expressionManager: {
			expressions: names.map( ( expressionName ) => ( { expressionName } ) ),
			setValue: ( name, value ) => values.set( name, value ),
			getValue: ( name ) => values.get( name ),
			resetValues: () => values.forEach( ( _, k ) => values.set( k, 0 ) ),
		},
		update: () => {},
	};

}

test( 'rig names bind to expressions, case and separators aside', () => {

	const driver = new VrmDriver( vrm( [ 'happy', 'aa', 'Surprised', 'blinkLeft' ] ) );
	assert.deepEqual( driver.targetNames, [ 'happy', 'aa', 'Surprised', 'blinkLeft' ] );
	const { bound, unbound } = driver.bind( [ 'happy', 'surprised', 'blink_left', 'oh' ] );
	assert.deepEqual( bound, [ 'happy', 'surprised', 'blink_left' ] );
	assert.deepEqual( unbound, [ 'oh' ] );
	driver.apply( [ 0.5, 0.25, 1, 0.7 ] );
	assert.deepEqual( driver.influences(), { happy: 0.5, aa: 0, Surprised: 0.25, blinkLeft: 1 } );

} );

test( 'once the gaze comes from pose.eyes the rig look weights are left out', () => {

	const driver = new VrmDriver( vrm( [ 'happy', 'lookLeft' ] ) );
	driver.bind( [ 'happy', 'lookLeft' ] );
	driver.apply( [ 0.2, 0.8 ] );
	assert.equal( driver.influences().lookLeft, 0.8 );
	driver.useGazeFromPose();
	assert.equal( driver.influences().lookLeft, 0 );
	driver.apply( [ 0.3, 0.9 ] );
	assert.deepEqual( driver.influences(), { happy: 0.3, lookLeft: 0 } );

} );
